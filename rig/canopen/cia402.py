"""CiA 402 power state machine of the drive, and the controller's enable sequence.

Pure logic, no I/O and no clock, so the simulated drive and tests share it. Call sequence
for the drive node:

1. ``PowerStateMachine()`` starts in *Not ready to switch on*; call ``initialise()`` once the
   node has booted (transition 1).
2. For every RPDO received: ``apply_controlword(cw)``; apply torque only while
   ``torque_enabled``; run the quick-stop ramp while ``quick_stop_active`` and call
   ``quick_stop_complete()`` when the cart has stopped.
3. On a detected fault: ``fault(code)``, then ``fault_reaction_complete()`` once the fault
   reaction (e.g. torque off) is done. Re-call ``fault`` if the condition persists after a reset.
4. After each of the above: send every ``take_emcy()`` result as an EMCY frame, and send
   ``statusword`` in the next TPDO1.

Transition numbers in comments are those of the CiA 402 state diagram.
"""

from __future__ import annotations

from collections import deque
from enum import Enum, IntEnum, IntFlag
from typing import Final

from rig.canopen.protocol import EmcyCode, error_register_for
from rig.errors import ConfigError, ProtocolError


class State(Enum):
    """The eight states of the CiA 402 power state machine."""

    NOT_READY_TO_SWITCH_ON = "Not ready to switch on"
    SWITCH_ON_DISABLED = "Switch on disabled"
    READY_TO_SWITCH_ON = "Ready to switch on"
    SWITCHED_ON = "Switched on"
    OPERATION_ENABLED = "Operation enabled"
    QUICK_STOP_ACTIVE = "Quick stop active"
    FAULT_REACTION_ACTIVE = "Fault reaction active"
    FAULT = "Fault"

    # Members are singletons compared by identity; Enum's own hash (of the name) is a
    # Python-level call that would double the cost of each controlword.
    __hash__ = object.__hash__


class Status(IntFlag):
    """Statusword (0x6041) bits."""

    READY_TO_SWITCH_ON = 0x0001
    SWITCHED_ON = 0x0002
    OPERATION_ENABLED = 0x0004
    FAULT = 0x0008
    VOLTAGE_ENABLED = 0x0010
    QUICK_STOP = 0x0020  # active low: 0 while a quick stop is in progress
    SWITCH_ON_DISABLED = 0x0040
    WARNING = 0x0080
    REMOTE = 0x0200  # the controlword is processed
    INTERNAL_LIMIT_ACTIVE = 0x0800  # e.g. target torque saturated at 0x6072
    FOLLOWS_COMMAND = 0x1000  # cyclic synchronous modes: the drive follows the target


class Command(IntEnum):
    """Controlword (0x6040) values of the device control commands.

    ``DISABLE_OPERATION`` is an alias of ``SWITCH_ON`` (same bits; the state decides).
    Fault reset is the rising edge of bit 7, ``FAULT_RESET``.
    """

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    DISABLE_OPERATION = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


_FAULT_RESET_BIT: Final = 0x0080

# (mask, value) that identifies each state in a statusword.
STATUSWORD_PATTERNS: Final[dict[State, tuple[int, int]]] = {
    State.NOT_READY_TO_SWITCH_ON: (0x004F, 0x0000),
    State.SWITCH_ON_DISABLED: (0x004F, 0x0040),
    State.READY_TO_SWITCH_ON: (0x006F, 0x0021),
    State.SWITCHED_ON: (0x006F, 0x0023),
    State.OPERATION_ENABLED: (0x006F, 0x0027),
    State.QUICK_STOP_ACTIVE: (0x006F, 0x0007),
    State.FAULT_REACTION_ACTIVE: (0x004F, 0x000F),
    State.FAULT: (0x004F, 0x0008),
}

# Voltage is always present in the simulation and the controlword always comes over CAN.
# Plain ints, precomputed: IntFlag arithmetic is several times slower than int arithmetic.
_ALWAYS: Final = int(Status.VOLTAGE_ENABLED | Status.REMOTE)
_STATUSWORD: Final[dict[State, int]] = {
    s: value | _ALWAYS for s, (_mask, value) in STATUSWORD_PATTERNS.items()
}
_STATUSWORD[State.OPERATION_ENABLED] |= int(Status.FOLLOWS_COMMAND)
_INTERNAL_LIMIT: Final = int(Status.INTERNAL_LIMIT_ACTIVE)

# (state, command) -> next state; pairs not listed leave the state unchanged.
_TRANSITIONS: Final[dict[tuple[State, Command], State]] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,  # 2
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): State.SWITCHED_ON,  # 3
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): State.OPERATION_ENABLED,  # 3 + 4
    (State.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,  # 7
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): State.SWITCH_ON_DISABLED,  # 7
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): State.OPERATION_ENABLED,  # 4
    (State.SWITCHED_ON, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,  # 6
    (State.SWITCHED_ON, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,  # 10
    (State.SWITCHED_ON, Command.QUICK_STOP): State.SWITCH_ON_DISABLED,  # 10
    (State.OPERATION_ENABLED, Command.DISABLE_OPERATION): State.SWITCHED_ON,  # 5
    (State.OPERATION_ENABLED, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,  # 8
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,  # 9
    (State.OPERATION_ENABLED, Command.QUICK_STOP): State.QUICK_STOP_ACTIVE,  # 11
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,  # 12
}


def _decode_command(controlword: int) -> Command | None:
    # CiA 402 table of device control commands; every command has bit 7 = 0.
    if controlword & 0x0082 == 0x0000:
        return Command.DISABLE_VOLTAGE
    if controlword & 0x0086 == 0x0002:
        return Command.QUICK_STOP
    if controlword & 0x0087 == 0x0006:
        return Command.SHUTDOWN
    if controlword & 0x008F == 0x0007:
        return Command.SWITCH_ON
    if controlword & 0x008F == 0x000F:
        return Command.ENABLE_OPERATION
    return None


# Bits 0-3 and 7 decide the command: a lookup table keeps the per-frame path cheap.
_COMMAND_BITS: Final = 0x008F
_COMMAND_OF: Final = tuple(_decode_command(cw) for cw in range(_COMMAND_BITS + 1))


def command_of(controlword: int) -> Command | None:
    """The device control command a controlword carries; None while bit 7 is set.

    Every command is defined with bit 7 = 0, so holding fault reset masks all of them.
    """
    return _COMMAND_OF[controlword & _COMMAND_BITS]


# Every pattern's mask lies within 0x006F, so those seven bits alone decide the state.
_STATE_BITS: Final = 0x006F
_STATE_OF_BITS: Final[dict[int, State]] = {
    bits: state
    for bits in range(_STATE_BITS + 1)
    if bits & ~_STATE_BITS == 0
    for state, (mask, value) in STATUSWORD_PATTERNS.items()
    if bits & mask == value
}


def state_from_statusword(statusword: int) -> State:
    """The power state a statusword reports; ProtocolError if it matches none."""
    try:
        return _STATE_OF_BITS[statusword & _STATE_BITS]
    except KeyError as exc:
        error = ProtocolError(f"statusword 0x{statusword:04X} matches no CiA 402 state")
        error.reason = "statusword matches no state"
        raise error from exc


# Enum attribute access costs 0.1-0.2 us on Python 3.11; the per-frame paths use these.
_OPERATION_ENABLED: Final = State.OPERATION_ENABLED
_QUICK_STOP_ACTIVE: Final = State.QUICK_STOP_ACTIVE
_FAULT: Final = State.FAULT


class PowerStateMachine:
    """The drive's CiA 402 power state machine (cyclic synchronous torque mode).

    ``quick_stop_option_code`` is object 0x605A: 0 switches off at once, 1-4 leave *Quick stop
    active* for *Switch on disabled* when the ramp is complete, 5-8 stay there and allow
    *Enable operation* again (transition 16).
    """

    def __init__(self, quick_stop_option_code: int = 2) -> None:
        if quick_stop_option_code not in range(9):
            raise ConfigError(
                f"quick stop option code 0x605A must be 0..8, got {quick_stop_option_code!r}"
            )
        self._qs_option = quick_stop_option_code
        # Per state: command -> next state, with this drive's quick-stop option applied.
        moves: dict[State, dict[Command | None, State]] = {state: {} for state in State}
        for (state, command), target in _TRANSITIONS.items():
            moves[state][command] = target
        if quick_stop_option_code == 0:  # "disable drive function": no ramp
            moves[State.OPERATION_ENABLED][Command.QUICK_STOP] = State.SWITCH_ON_DISABLED
        if quick_stop_option_code >= 5:  # 16
            moves[State.QUICK_STOP_ACTIVE][Command.ENABLE_OPERATION] = State.OPERATION_ENABLED
        self._moves = moves
        self._state = State.NOT_READY_TO_SWITCH_ON
        self._last_controlword = 0
        self._error_code = 0
        self._emcy: deque[tuple[int, int]] = deque()
        #: Set by the drive node while it limits the torque; reported in statusword bit 11.
        self.internal_limit_active = False

    @property
    def state(self) -> State:
        """The current power state."""
        return self._state

    @property
    def statusword(self) -> int:
        """Object 0x6041 for the current state."""
        sw = _STATUSWORD[self._state]
        return sw | _INTERNAL_LIMIT if self.internal_limit_active else sw

    @property
    def torque_enabled(self) -> bool:
        """True only in *Operation enabled*: the target torque is applied."""
        return self._state is _OPERATION_ENABLED

    @property
    def quick_stop_active(self) -> bool:
        """True in *Quick stop active*: the drive runs its quick-stop ramp."""
        return self._state is _QUICK_STOP_ACTIVE

    @property
    def error_code(self) -> int:
        """Object 0x603F: the code of the present fault, 0 when there is none."""
        return self._error_code

    @property
    def error_register(self) -> int:
        """Object 0x1001 for the present fault, 0 when there is none."""
        return error_register_for(self._error_code)

    def initialise(self) -> None:
        """Initialisation done (transition 1); no effect outside *Not ready to switch on*."""
        if self._state is State.NOT_READY_TO_SWITCH_ON:
            self._state = State.SWITCH_ON_DISABLED

    def apply_controlword(self, controlword: int) -> State:
        """Process one received controlword (0x6040); returns the new state."""
        rising_reset = controlword & ~self._last_controlword & _FAULT_RESET_BIT
        self._last_controlword = controlword
        if self._state is _FAULT:
            if rising_reset:  # 15
                self._state = State.SWITCH_ON_DISABLED
                self._error_code = 0
                self._emcy.append((int(EmcyCode.NO_ERROR), 0))
            return self._state
        # Not ready, fault reaction active: empty tables, commands are ignored.
        target = self._moves[self._state].get(_COMMAND_OF[controlword & _COMMAND_BITS])
        if target is not None:
            self._state = target
        return self._state

    def quick_stop(self) -> None:
        """Quick stop raised inside the drive, e.g. on heartbeat loss with 0x6007 = 3.

        Same effect as a quick stop command, but leaves the fault-reset edge detection alone.
        """
        target = self._moves[self._state].get(Command.QUICK_STOP)
        if target is not None:
            self._state = target

    def quick_stop_complete(self) -> None:
        """The quick-stop ramp has finished (transition 12 for option codes 1-4)."""
        if self._state is _QUICK_STOP_ACTIVE and self._qs_option <= 4:
            self._state = State.SWITCH_ON_DISABLED

    def fault(self, error_code: int) -> None:
        """A fault was detected (transition 13): queue its EMCY, enter *Fault reaction active*.

        A repeat of the present code while still faulted queues nothing, so a node may call
        this every cycle the condition lasts.
        """
        if not 0 < error_code <= 0xFFFF:
            raise ProtocolError(f"fault needs an EMCY error code 0x0001..0xFFFF, got {error_code}")
        in_fault = self._state in (State.FAULT_REACTION_ACTIVE, State.FAULT)
        if in_fault and error_code == self._error_code:
            return
        self._error_code = error_code
        self._emcy.append((error_code, error_register_for(error_code)))
        if not in_fault:
            self._state = State.FAULT_REACTION_ACTIVE

    def fault_reaction_complete(self) -> None:
        """The fault reaction has finished (transition 14)."""
        if self._state is State.FAULT_REACTION_ACTIVE:
            self._state = State.FAULT

    def take_emcy(self) -> tuple[int, int] | None:
        """The oldest EMCY still to send, as ``(error code, error register)``, or None."""
        return self._emcy.popleft() if self._emcy else None


# Controller side: the command that moves each state towards Operation enabled (Fault aside).
# In Quick stop active, Enable operation re-enables only with 0x605A = 5..8; otherwise the
# drive finishes its ramp, reports Switch on disabled and the sequence starts over. Not ready
# and Fault reaction active wait with 0x0000, which also keeps bit 7 low for a later edge.
_ENABLE_STEP: Final[dict[State, int]] = {
    State.NOT_READY_TO_SWITCH_ON: Command.DISABLE_VOLTAGE.value,
    State.SWITCH_ON_DISABLED: Command.SHUTDOWN.value,
    State.READY_TO_SWITCH_ON: Command.SWITCH_ON.value,
    State.SWITCHED_ON: Command.ENABLE_OPERATION.value,
    State.OPERATION_ENABLED: Command.ENABLE_OPERATION.value,
    State.QUICK_STOP_ACTIVE: Command.ENABLE_OPERATION.value,
    State.FAULT_REACTION_ACTIVE: Command.DISABLE_VOLTAGE.value,
}


def next_controlword(statusword: int, last_controlword: int = 0) -> int:
    """Controller side: the controlword that moves a drive towards *Operation enabled*.

    Call it once per received TPDO1 with the controlword sent last; the result is idempotent
    against a stale statusword (a repeated command is a no-op in the state it leads to), so
    bus latency does no harm. Fault reset needs a rising edge of bit 7, hence the 0x0000 in
    between when the last controlword already had it set.
    """
    state = state_from_statusword(statusword)
    if state is _FAULT:
        return 0x0000 if last_controlword & _FAULT_RESET_BIT else _FAULT_RESET_BIT
    return _ENABLE_STEP[state]
