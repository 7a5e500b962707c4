"""The controller node: SYNC producer, NMT master, full-state feedback on received PDOs.

Every control period it sends SYNC. The drive and encoders answer with their TPDOs; once all
four feedback PDOs of a cycle have arrived (after the bus latency) it rebuilds the state from
the raw counts, computes u = -K x, saturates it, and sends the drive's RPDO1 (controlword and
target torque). Until the drive reports *Operation enabled* it runs the CiA 402 enable
sequence with zero torque. It never sees the plant, only frames.

Supervision (rig.control.supervision): on missing feedback, an EMCY, a statusword that matches
no state, or a drive that leaves *Operation enabled*, it sends quick stop with zero torque and
keeps doing so; a drive in *Fault* is reset only with ``ControllerConfig.reenable``.
"""

from __future__ import annotations

from typing import Final

from mypy_extensions import mypyc_attr

from rig.bus.frames import Frame, new_frame
from rig.bus.node import Node
from rig.canopen.cia402 import (
    STATUSWORD_PATTERNS,
    Command,
    State,
    next_controlword,
    state_from_statusword,
)
from rig.canopen.protocol import (
    CobId,
    EmcyCode,
    NmtCommand,
    NmtState,
    RawScale,
    Scaling,
    decode_drive_tpdo1,
    decode_drive_tpdo2,
    decode_emcy,
    decode_encoder_tpdo1,
    encode_heartbeat,
    encode_nmt,
    encode_rpdo1,
    encode_sync,
    feedback_in_si,
)
from rig.control.supervision import ControllerSupervisor
from rig.errors import ProtocolError
from rig.plant_state import STATE_NAMES
from rig.rig_config import FEEDBACK_IDS, ControllerConfig, RigConfig

# Final: compiled, a C static each (a plain module global is a dict look-up per use)
_OPERATION_ENABLED_MASK: Final = STATUSWORD_PATTERNS[State.OPERATION_ENABLED][0]
_OPERATION_ENABLED: Final = STATUSWORD_PATTERNS[State.OPERATION_ENABLED][1]
_ALL_FEEDBACK: Final = 0b1111
_SYNC: Final = Frame(int(CobId.SYNC), encode_sync())
_DRIVE_TPDO1: Final = int(CobId.DRIVE_TPDO1)
_DRIVE_TPDO2: Final = int(CobId.DRIVE_TPDO2)
_DRIVE_RPDO1: Final = int(CobId.DRIVE_RPDO1)
_ENC_LOWER: Final = int(CobId.ENC_LOWER_TPDO1)
_ENC_UPPER: Final = int(CobId.ENC_UPPER_TPDO1)
_EMCY_IDS: Final = frozenset({int(CobId.DRIVE_EMCY), int(CobId.ENC_LOWER_EMCY),
                              int(CobId.ENC_UPPER_EMCY)})
_QUICK_STOP: Final = int(Command.QUICK_STOP)
_FAULT: Final = State.FAULT


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled: see rig.compiled
class ControllerNode(Node):
    name = "controller"
    accepts = frozenset(FEEDBACK_IDS) | _EMCY_IDS

    def __init__(self, rig: RigConfig, controller: ControllerConfig) -> None:
        super().__init__()
        self.rig = rig
        self.config = controller
        s: Scaling = rig.scaling
        # the conversions, native calls; its factors feed rig.feedback_state's arithmetic
        # (feedback_in_si)
        self._scale: RawScale = s.raw
        self._relative_upper = rig.upper_encoder == "relative"
        self._k = tuple(float(g) for g in controller.gains)
        self._raw = [0, 0, 0, 0, 0, 0, 0]  # statusword, pos, vel, th1, w1, th2, w2 (raw)
        self._have = 0
        self._controlword = 0
        self.syncs_skipped = 0  # SYNC cycles missed by waking late (real time only)
        self.commands = 0
        self.saturated = 0
        self.supervisor = ControllerSupervisor(rig, reenable=controller.reenable)
        #: RPDO1 payloads sent, counted (the drive's applied ones are checked against them);
        #: a dict: a Counter's item assignment costs a Python-level call when compiled
        self.sent: dict[bytes, int] = {}
        self.emcy_received: dict[str, int] = {}

    def start(self, now_ns: int) -> None:
        port = self.port
        port.send(Frame(int(CobId.CONTROLLER_HEARTBEAT), encode_heartbeat(NmtState.BOOT_UP)))
        port.send(Frame(int(CobId.NMT), encode_nmt(NmtCommand.START, 0)))  # all nodes
        port.arm_timer(now_ns + self.rig.control_period_ns, "sync")
        port.arm_timer(now_ns + self.rig.heartbeat_period_ns, "heartbeat")

    def on_timer(self, tag: str, now_ns: int) -> None:
        port = self.port
        if tag == "sync":
            stop = self.supervisor.tick(now_ns)  # counts the SYNC (cycles)
            if stop is not None:
                self._stopped(stop)
            port.send(_SYNC)
            # A SYNC producer that woke late sends one SYNC, then goes on at the next grid
            # point after the time it woke: the cycles it missed are skipped, not sent all at
            # once (a burst samples every sensor at one instant, and each SYNC in it would be
            # owed an answer that cannot have come yet).
            period = self.rig.control_period_ns
            missed = port.timer_late_ns() // period
            self.syncs_skipped += missed
            port.arm_timer(now_ns + (missed + 1) * period, "sync")
        elif tag == "heartbeat":
            port.send(Frame(int(CobId.CONTROLLER_HEARTBEAT),
                            encode_heartbeat(NmtState.OPERATIONAL)))
            port.arm_timer(now_ns + self.rig.heartbeat_period_ns, "heartbeat")

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        cid, raw = frame.can_id, self._raw
        if cid == _DRIVE_TPDO1:
            statusword, position = decode_drive_tpdo1(frame.data)
            state_from_statusword(statusword)  # a statusword of no state: refused, a fault
            raw[0], raw[1] = statusword, position
            self._have |= 1
        elif cid == _DRIVE_TPDO2:
            raw[2], _ = decode_drive_tpdo2(frame.data)
            self._have |= 2
        elif cid == _ENC_LOWER:
            raw[3], raw[4] = decode_encoder_tpdo1(frame.data)
            self._have |= 4
        elif cid == _ENC_UPPER:
            raw[5], raw[6] = decode_encoder_tpdo1(frame.data)
            self._have |= 8
        else:
            self._emcy(frame, now_ns)
            return
        if self._have == _ALL_FEEDBACK:
            self._have = 0
            self.supervisor.feedback_seen(now_ns)
            self._command()

    def _emcy(self, frame: Frame, now_ns: int) -> None:
        code, register, _ = decode_emcy(frame.data)
        key = f"0x{frame.can_id:03X}:0x{code:04X}"
        self.emcy_received[key] = self.emcy_received.get(key, 0) + 1
        self.port.event(self.name, "emcy", {"can_id": frame.can_id, "code": code,
                                            "register": register})
        if code != EmcyCode.NO_ERROR:
            stop = self.supervisor.stop(f"EMCY 0x{code:04X} from 0x{frame.can_id:03X}",
                                        now_ns, now_ns)
            if stop is not None:
                self._stopped(stop)

    def on_rejected(self, frame: Frame, reason: str, error: ProtocolError | None,
                    now_ns: int) -> None:
        if frame.can_id == _DRIVE_TPDO1 and error is not None and not frame.is_remote \
                and reason == "statusword matches no state":
            stop = self.supervisor.stop("feedback fault: " + str(error), now_ns, now_ns)
            if stop is not None:
                self._stopped(stop)

    def _stopped(self, record: dict[str, object]) -> None:
        """A safe stop was latched: report it and quick-stop the drive now."""
        self.port.event(self.name, "safe stop", record)
        self._send_command(_QUICK_STOP, 0)

    def _send_command(self, controlword: int, torque_permille: int) -> None:
        self._controlword = controlword
        self.commands += 1
        data = encode_rpdo1(controlword, torque_permille)
        sent = self.sent
        sent[data] = sent.get(data, 0) + 1
        self.port.send(new_frame(Frame, (_DRIVE_RPDO1, data, False, False)))

    @property
    def cycles(self) -> int:
        """SYNCs sent (the supervisor counts them)."""
        return self.supervisor.syncs

    def state_estimate(self) -> tuple[float, float, float, float, float, float]:
        """[x, theta1, theta2, dx, dtheta1, dtheta2] from the last raw feedback (SI units)."""
        r, scale = self._raw, self._scale
        return feedback_in_si(scale.counts_per_rad, scale.inc_per_m, self._relative_upper,
                              r[1], r[2], r[3], r[4], r[5], r[6])

    def _command(self) -> None:
        statusword = self._raw[0]
        enabled = statusword & _OPERATION_ENABLED_MASK == _OPERATION_ENABLED
        sup = self.supervisor
        if enabled:
            sup.was_enabled = True
        elif not sup.stopped:
            state = state_from_statusword(statusword)
            if sup.was_enabled:
                stop = sup.stop(f"drive left Operation enabled: {state.value}",
                                self.port.now_ns(), self.port.now_ns())
            elif state is _FAULT and not sup.reenable:
                stop = sup.stop("drive in Fault (no automatic fault reset)",
                                self.port.now_ns(), self.port.now_ns())
            else:
                stop = None
            if stop is not None:
                self.port.event(self.name, "safe stop", stop)
        if sup.stopped and not sup.may_resume():
            self._send_command(_QUICK_STOP, 0)
            self.command_sent(0.0)
            return
        self._controlword = next_controlword(statusword, self._controlword)
        x = self.feedback_state(self.state_estimate())
        k = self._k
        force = -(k[0] * x[0] + k[1] * x[1] + k[2] * x[2] + k[3] * x[3] + k[4] * x[4]
                  + k[5] * x[5])
        limit = self.config.max_force_n
        if not enabled:  # the enable sequence runs with zero torque
            force = 0.0
        elif force > limit or force < -limit:
            force = limit if force > 0 else -limit
            self.saturated += 1
        self._send_command(self._controlword, self._scale.force_to_torque_permille(force))
        port = self.port
        if port.recording():
            values = {name: x[i] for i, name in enumerate(STATE_NAMES)}  # not zip(): a call
            values["force_n"] = force
            values["enabled"] = float(enabled)
            port.record("/controller/command", values)
        self.command_sent(force)

    # --- extension points for other control laws (rig.control.predictor) -------------
    def feedback_state(self, measured: tuple[float, ...]) -> tuple[float, ...]:
        """The state the command is computed from, given the measured one (default: as is).

        Called once per complete feedback set, before ``command_sent``.
        """
        return measured

    def command_sent(self, force_n: float) -> None:
        """Called after each RPDO1 with the force (N) it commands (0 before enabling)."""

    def summary(self) -> dict[str, object]:
        return {"sync_cycles": self.cycles, "syncs_skipped": self.syncs_skipped,
                "commands": self.commands,
                "saturated_commands": self.saturated, "rejected": dict(self.rejected),
                "emcy_received": dict(self.emcy_received),
                "safe_stops": list(self.supervisor.stops)}

