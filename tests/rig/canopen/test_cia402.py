"""The CiA 402 power state machine and the controller's enable sequence."""

from __future__ import annotations

import random
from collections import deque

import pytest

from rig.canopen.cia402 import (
    STATUSWORD_PATTERNS,
    Command,
    PowerStateMachine,
    State,
    command_of,
    next_controlword,
    state_from_statusword,
)
from rig.errors import ConfigError, ProtocolError

# Statusword patterns as CiA 402 tabulates them (x = don't care), written out independently of
# the module's table: (mask, value).
PATTERNS = {
    State.NOT_READY_TO_SWITCH_ON: (0b0100_1111, 0b0000_0000),  # xxxx xxxx x0xx 0000
    State.SWITCH_ON_DISABLED: (0b0100_1111, 0b0100_0000),  # xxxx xxxx x1xx 0000
    State.READY_TO_SWITCH_ON: (0b0110_1111, 0b0010_0001),  # xxxx xxxx x01x 0001
    State.SWITCHED_ON: (0b0110_1111, 0b0010_0011),  # xxxx xxxx x01x 0011
    State.OPERATION_ENABLED: (0b0110_1111, 0b0010_0111),  # xxxx xxxx x01x 0111
    State.QUICK_STOP_ACTIVE: (0b0110_1111, 0b0000_0111),  # xxxx xxxx x00x 0111
    State.FAULT_REACTION_ACTIVE: (0b0100_1111, 0b0000_1111),  # xxxx xxxx x0xx 1111
    State.FAULT: (0b0100_1111, 0b0000_1000),  # xxxx xxxx x0xx 1000
}

SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP = 0x06, 0x07, 0x0F, 0x00, 0x02
FAULT_RESET = 0x80


def _assert_state(sm: PowerStateMachine, state: State) -> None:
    assert sm.state is state
    mask, value = PATTERNS[state]
    assert sm.statusword & mask == value, (state, hex(sm.statusword))
    assert state_from_statusword(sm.statusword) is state
    assert sm.torque_enabled == (state is State.OPERATION_ENABLED)
    assert sm.quick_stop_active == (state is State.QUICK_STOP_ACTIVE)


def _machine(state: State, quick_stop_option_code: int = 2) -> PowerStateMachine:
    """A machine driven (by its public interface only) into ``state``."""
    sm = PowerStateMachine(quick_stop_option_code)
    if state is State.NOT_READY_TO_SWITCH_ON:
        return sm
    sm.initialise()
    path = {
        State.SWITCH_ON_DISABLED: [],
        State.READY_TO_SWITCH_ON: [SHUTDOWN],
        State.SWITCHED_ON: [SHUTDOWN, SWITCH_ON],
        State.OPERATION_ENABLED: [SHUTDOWN, SWITCH_ON, ENABLE],
        State.QUICK_STOP_ACTIVE: [SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP],
    }
    if state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
        sm.fault(0x5000)
        if state is State.FAULT:
            sm.fault_reaction_complete()
        while sm.take_emcy() is not None:
            pass
    else:
        for cw in path[state]:
            sm.apply_controlword(cw)
    _assert_state(sm, state)
    return sm


def test_every_state_reports_its_statusword_pattern() -> None:
    for state in State:
        _assert_state(_machine(state), state)


def test_patterns_tell_states_apart() -> None:
    words = {state: _machine(state).statusword for state in State}
    for state, word in words.items():
        matches = [s for s, (mask, value) in PATTERNS.items() if word & mask == value]
        assert matches == [state]


def test_any_dont_care_bits_decode_to_the_state() -> None:
    # A real drive sets the x bits as it likes (warning, target reached, manufacturer bits).
    rng = random.Random(402)
    for state, (mask, value) in PATTERNS.items():
        for _ in range(200):
            word = value | (rng.randrange(0x10000) & ~mask)
            assert state_from_statusword(word) is state, hex(word)


def test_statusword_extra_bits() -> None:
    sm = _machine(State.OPERATION_ENABLED)
    assert sm.statusword & 0x0210 == 0x0210  # voltage enabled, remote
    assert sm.statusword & 0x1000  # cyclic synchronous mode: drive follows the target
    assert not sm.statusword & 0x0800
    sm.internal_limit_active = True
    assert sm.statusword & 0x0800
    assert state_from_statusword(sm.statusword) is State.OPERATION_ENABLED


def test_enable_sequence() -> None:
    sm = PowerStateMachine()
    _assert_state(sm, State.NOT_READY_TO_SWITCH_ON)
    assert sm.apply_controlword(SHUTDOWN) is State.NOT_READY_TO_SWITCH_ON  # still booting
    sm.initialise()
    _assert_state(sm, State.SWITCH_ON_DISABLED)
    assert sm.apply_controlword(SHUTDOWN) is State.READY_TO_SWITCH_ON  # 2
    assert sm.apply_controlword(SWITCH_ON) is State.SWITCHED_ON  # 3
    assert not sm.torque_enabled
    assert sm.apply_controlword(ENABLE) is State.OPERATION_ENABLED  # 4
    assert sm.torque_enabled
    assert sm.apply_controlword(ENABLE) is State.OPERATION_ENABLED  # repeat is a no-op


@pytest.mark.parametrize(
    ("start", "controlword", "end"),
    [
        (State.SWITCH_ON_DISABLED, SWITCH_ON, State.SWITCH_ON_DISABLED),  # no skipping
        (State.SWITCH_ON_DISABLED, ENABLE, State.SWITCH_ON_DISABLED),
        (State.SWITCH_ON_DISABLED, QUICK_STOP, State.SWITCH_ON_DISABLED),
        (State.READY_TO_SWITCH_ON, ENABLE, State.OPERATION_ENABLED),  # 3 + 4
        (State.READY_TO_SWITCH_ON, DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED),  # 7
        (State.READY_TO_SWITCH_ON, QUICK_STOP, State.SWITCH_ON_DISABLED),  # 7
        (State.SWITCHED_ON, SHUTDOWN, State.READY_TO_SWITCH_ON),  # 6
        (State.SWITCHED_ON, DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED),  # 10
        (State.SWITCHED_ON, QUICK_STOP, State.SWITCH_ON_DISABLED),  # 10
        (State.OPERATION_ENABLED, SWITCH_ON, State.SWITCHED_ON),  # 5 (disable operation)
        (State.OPERATION_ENABLED, SHUTDOWN, State.READY_TO_SWITCH_ON),  # 8
        (State.OPERATION_ENABLED, 0x0E, State.READY_TO_SWITCH_ON),  # 8, bit 3 don't care
        (State.OPERATION_ENABLED, DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED),  # 9
        (State.OPERATION_ENABLED, 0x0D, State.SWITCH_ON_DISABLED),  # 9, only bit 1 matters
        (State.OPERATION_ENABLED, QUICK_STOP, State.QUICK_STOP_ACTIVE),  # 11
        (State.OPERATION_ENABLED, 0x0B, State.QUICK_STOP_ACTIVE),  # 11, bits 0 and 3 x
        (State.QUICK_STOP_ACTIVE, DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED),  # 12
        (State.QUICK_STOP_ACTIVE, ENABLE, State.QUICK_STOP_ACTIVE),  # no 16 with option 2
        (State.QUICK_STOP_ACTIVE, SHUTDOWN, State.QUICK_STOP_ACTIVE),
        (State.FAULT, ENABLE, State.FAULT),
        (State.FAULT, SHUTDOWN, State.FAULT),
        (State.FAULT_REACTION_ACTIVE, FAULT_RESET, State.FAULT_REACTION_ACTIVE),
        (State.OPERATION_ENABLED, 0x0100 | ENABLE, State.OPERATION_ENABLED),  # halt bit: no state
    ],
)
def test_transitions(start: State, controlword: int, end: State) -> None:
    sm = _machine(start)
    assert sm.apply_controlword(controlword) is end
    _assert_state(sm, end)


def test_command_decoding() -> None:
    assert command_of(0x0006) is Command.SHUTDOWN
    assert command_of(0x000E) is Command.SHUTDOWN
    assert command_of(0x0007) is Command.SWITCH_ON is Command.DISABLE_OPERATION
    assert command_of(0x000F) is Command.ENABLE_OPERATION
    assert command_of(0x0000) is Command.DISABLE_VOLTAGE
    assert command_of(0x0009) is Command.DISABLE_VOLTAGE
    assert command_of(0x0002) is Command.QUICK_STOP
    assert command_of(0x000B) is Command.QUICK_STOP
    for cw in (0x0080, 0x0086, 0x0087, 0x008F):  # bit 7 masks every command
        assert command_of(cw) is None


def test_held_fault_reset_bit_blocks_commands() -> None:
    sm = _machine(State.SWITCH_ON_DISABLED)
    assert sm.apply_controlword(FAULT_RESET | SHUTDOWN) is State.SWITCH_ON_DISABLED


def test_quick_stop_then_ramp_complete() -> None:
    sm = _machine(State.QUICK_STOP_ACTIVE)
    assert not sm.torque_enabled
    assert sm.statusword & 0x0020 == 0  # quick stop bit is active low
    sm.quick_stop_complete()  # 12 (option code 2)
    _assert_state(sm, State.SWITCH_ON_DISABLED)
    sm.quick_stop_complete()  # outside quick stop: no effect
    _assert_state(sm, State.SWITCH_ON_DISABLED)


def test_quick_stop_option_codes() -> None:
    stay = _machine(State.QUICK_STOP_ACTIVE, quick_stop_option_code=6)
    stay.quick_stop_complete()
    _assert_state(stay, State.QUICK_STOP_ACTIVE)  # 5..8 hold in quick stop
    assert stay.apply_controlword(ENABLE) is State.OPERATION_ENABLED  # 16
    off = _machine(State.OPERATION_ENABLED, quick_stop_option_code=0)
    assert off.apply_controlword(QUICK_STOP) is State.SWITCH_ON_DISABLED  # no ramp
    for bad in (-1, 9):
        with pytest.raises(ConfigError):
            PowerStateMachine(bad)


def test_local_quick_stop() -> None:
    sm = _machine(State.OPERATION_ENABLED)
    sm.quick_stop()  # e.g. controller heartbeat lost, 0x6007 = 3
    _assert_state(sm, State.QUICK_STOP_ACTIVE)
    ready = _machine(State.SWITCHED_ON)
    ready.quick_stop()
    _assert_state(ready, State.SWITCH_ON_DISABLED)
    faulted = _machine(State.FAULT)
    faulted.quick_stop()
    _assert_state(faulted, State.FAULT)


def test_fault_and_fault_reset() -> None:
    sm = _machine(State.OPERATION_ENABLED)
    assert sm.take_emcy() is None
    sm.fault(0x2310)  # 13: continuous over-current
    _assert_state(sm, State.FAULT_REACTION_ACTIVE)
    assert sm.take_emcy() == (0x2310, 0x03)  # generic + current
    assert sm.take_emcy() is None
    assert (sm.error_code, sm.error_register) == (0x2310, 0x03)
    sm.fault_reaction_complete()  # 14
    _assert_state(sm, State.FAULT)
    sm.fault(0x2310)  # the condition lasts: no repeated EMCY
    assert sm.take_emcy() is None
    assert sm.apply_controlword(FAULT_RESET) is State.SWITCH_ON_DISABLED  # 15
    assert sm.take_emcy() == (0x0000, 0x00)  # error reset
    assert (sm.error_code, sm.error_register) == (0, 0)
    _assert_state(sm, State.SWITCH_ON_DISABLED)


def test_fault_reset_needs_a_rising_edge() -> None:
    sm = _machine(State.OPERATION_ENABLED)
    sm.apply_controlword(FAULT_RESET | ENABLE)  # bit 7 high while still enabled
    sm.fault(0x5000)
    sm.fault_reaction_complete()
    assert sm.apply_controlword(FAULT_RESET) is State.FAULT  # still high: no edge
    assert sm.apply_controlword(0x0000) is State.FAULT
    assert sm.apply_controlword(FAULT_RESET) is State.SWITCH_ON_DISABLED


def test_new_fault_while_faulted_sends_a_new_emcy() -> None:
    sm = _machine(State.FAULT)
    sm.fault(0x4310)
    _assert_state(sm, State.FAULT)
    assert sm.take_emcy() == (0x4310, 0x09)
    with pytest.raises(ProtocolError):
        sm.fault(0)


def test_fault_from_every_state() -> None:
    for state in State:
        sm = _machine(state)
        sm.fault(0x1000)
        assert sm.state in (State.FAULT_REACTION_ACTIVE, State.FAULT)
        assert not sm.torque_enabled


def test_unknown_statusword_raises() -> None:
    with pytest.raises(ProtocolError, match="0x0001"):
        state_from_statusword(0x0001)  # x0x0 0001: no state


# ---- controller side --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("state", "last", "expected"),
    [
        (State.SWITCH_ON_DISABLED, 0, SHUTDOWN),
        (State.READY_TO_SWITCH_ON, SHUTDOWN, SWITCH_ON),
        (State.SWITCHED_ON, SWITCH_ON, ENABLE),
        (State.OPERATION_ENABLED, ENABLE, ENABLE),
        (State.QUICK_STOP_ACTIVE, QUICK_STOP, ENABLE),  # not 0x00: that would cut the ramp
        (State.FAULT, 0, FAULT_RESET),
        (State.FAULT, FAULT_RESET, 0x0000),
        (State.FAULT_REACTION_ACTIVE, 0, 0x0000),
        (State.NOT_READY_TO_SWITCH_ON, 0, 0x0000),
    ],
)
def test_next_controlword(state: State, last: int, expected: int) -> None:
    assert next_controlword(_machine(state).statusword, last) == expected


@pytest.mark.parametrize("latency_cycles", [0, 1, 2, 3])
@pytest.mark.parametrize(
    "start", [State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.FAULT]
)
def test_enable_sequence_reaches_operation_enabled_despite_latency(
    start: State, latency_cycles: int
) -> None:
    sm = _machine(start)
    # The controller sees the statusword latency_cycles old; the drive gets the command at once.
    seen: deque[int] = deque([sm.statusword] * (latency_cycles + 1), maxlen=latency_cycles + 1)
    cw = FAULT_RESET  # worst case for a fault: bit 7 already high
    for _ in range(6 * (latency_cycles + 1) + 4):
        cw = next_controlword(seen[0], cw)
        sm.apply_controlword(cw)
        seen.append(sm.statusword)
    _assert_state(sm, State.OPERATION_ENABLED)


def test_enable_sequence_resumes_quick_stop_that_holds() -> None:
    sm = _machine(State.QUICK_STOP_ACTIVE, quick_stop_option_code=6)
    sm.apply_controlword(next_controlword(sm.statusword, QUICK_STOP))  # 16
    _assert_state(sm, State.OPERATION_ENABLED)


def test_enable_sequence_recovers_from_quick_stop() -> None:
    sm = _machine(State.QUICK_STOP_ACTIVE)
    cw = QUICK_STOP
    for cycle in range(8):
        if cycle == 2:
            sm.quick_stop_complete()
        cw = next_controlword(sm.statusword, cw)
        sm.apply_controlword(cw)
    _assert_state(sm, State.OPERATION_ENABLED)


def test_the_controller_counts_only_sent_commands_as_saturated() -> None:
    """While the drive is not enabled the controller sends zero torque: not a saturation."""
    from rig.bus.frames import Frame
    from rig.canopen.protocol import (
        CobId,
        decode_rpdo1,
        encode_drive_tpdo1,
        encode_drive_tpdo2,
        encode_encoder_tpdo1,
    )
    from rig.control.controller import ControllerNode
    from rig.replay.check import CapturePort
    from rig.rig_config import ControllerConfig, RigConfig

    node = ControllerNode(RigConfig(), ControllerConfig(gains=(0.0, -1000.0, 0.0, 0.0, 0.0, 0.0),
                                                        max_force_n=10.0))
    port = CapturePort(node.name)
    node.attach(port)

    def cycle(state: State) -> int:
        statusword = STATUSWORD_PATTERNS[state][1]
        for cid, data in ((CobId.DRIVE_TPDO1, encode_drive_tpdo1(statusword, 0)),
                          (CobId.DRIVE_TPDO2, encode_drive_tpdo2(0, 0)),
                          (CobId.ENC_LOWER_TPDO1, encode_encoder_tpdo1(2000, 0)),  # ~44 deg
                          (CobId.ENC_UPPER_TPDO1, encode_encoder_tpdo1(0, 0))):
            node.on_frame(Frame(int(cid), data), 0)
        return decode_rpdo1(port.sent[-1].frame.data)[1]

    assert cycle(State.SWITCH_ON_DISABLED) == 0 and node.saturated == 0
    assert cycle(State.OPERATION_ENABLED) != 0 and node.saturated == 1
