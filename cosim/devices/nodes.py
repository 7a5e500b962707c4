"""The simulated CANopen devices that put the plant on the bus: one drive, two encoders.

They are what real hardware replaces: a CiA 402 drive in cyclic synchronous torque mode that
reports cart position and velocity through its motor encoder and belt pulley, and two CiA 406
encoders on the pendulum joints. Each answers SYNC with its TPDO, sampled at the moment SYNC
arrives and quantized to whole counts as the real sensor would be.
"""

from __future__ import annotations

import random
from typing import Final, Protocol

from mypy_extensions import mypyc_attr

from cosim.devices import device_od
from cosim.devices.canopen_slave import CanOpenSlave
from cosim.sim_config import SimConfig
from rig.bus.frames import Frame
from rig.canopen.cia402 import PowerStateMachine, State
from rig.canopen.protocol import (
    DRIVE_EDS_PATH,
    EMCY_BASE,
    ENCODER_EDS_PATH,
    HEARTBEAT_BASE,
    SDO_RX_BASE,
    CobId,
    EmcyCode,
    NmtCommand,
    NmtState,
    NodeId,
    RawScale,
    decode_heartbeat_state,
    decode_nmt,
    encode_emcy,
    encode_heartbeat,
    error_register_for,
)
from rig.canopen.supervision import Watchdog
from rig.errors import FrameLengthError, ProtocolError
from rig.rig_config import RigConfig

# Final: compiled, a C static each (a plain module global is a dict look-up per use)
_SYNC: Final = int(CobId.SYNC)
_NMT: Final = int(CobId.NMT)
_RPDO1: Final = int(CobId.DRIVE_RPDO1)
_CONTROLLER_HB: Final = int(CobId.CONTROLLER_HEARTBEAT)


class PlantAccess(Protocol):
    """What the plant-side nodes may do to the plant, at the current time of the run."""

    def plant_state(self) -> tuple[float, float, float, float, float, float]:
        """[x, theta1, theta2, dx, dtheta1, dtheta2] now (m, rad, m/s, rad/s)."""

    def set_force(self, force_n: float) -> None:
        """Force on the cart from now on, N."""

    def at_limit(self) -> bool:
        """Whether the cart rests against an end stop."""


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled: see rig.compiled
class _CanOpenDevice(CanOpenSlave):
    """NMT slave behaviour shared by the devices: boot-up, heartbeat, start/stop, resets.

    The object dictionary, SDO server and PDO mapping are cosim.devices.canopen_slave's.
    """

    node_id: int = 0

    def __init__(self, rig: RigConfig) -> None:
        super().__init__(device_od.defaults(self, rig), rig.heartbeat_period_ns)
        self.rig = rig
        self._hb = Frame(HEARTBEAT_BASE + self.node_id, b"")
        self._hb_armed = False
        self.emcy_sent: dict[int, int] = {}

    def start(self, now_ns: int) -> None:
        self.port.send(self._hb._replace(data=encode_heartbeat(NmtState.BOOT_UP)))
        self.arm_heartbeat(now_ns)

    def on_timer(self, tag: str, now_ns: int) -> None:
        if tag == "heartbeat":
            self._hb_armed = False
            if self.heartbeat_period_ns:  # 0x1017 = 0: no heartbeat
                self.send_heartbeat()
                self.arm_heartbeat(now_ns)

    def arm_heartbeat(self, now_ns: int) -> None:
        if not self._hb_armed and self.heartbeat_period_ns:
            self._hb_armed = True
            self.port.arm_timer(now_ns + self.heartbeat_period_ns, "heartbeat")

    def send_heartbeat(self, state: NmtState | None = None) -> None:
        """Report the NMT state (first changed to ``state``, when given) in a heartbeat."""
        if state is not None:
            self.nmt_state = state
        self.port.send(self._hb._replace(data=encode_heartbeat(self.nmt_state)))

    def send_emcy(self, code: int) -> None:
        """Send an EMCY (not in NMT Stopped, where CiA 301 allows only NMT and heartbeat)."""
        if self.nmt_state != NmtState.STOPPED:
            self.emcy_sent[code] = self.emcy_sent.get(code, 0) + 1
            self.port.send(Frame(EMCY_BASE + self.node_id,
                                 encode_emcy(code, error_register_for(code))))

    def on_rejected(self, frame: Frame, reason: str, error: ProtocolError | None,
                    now_ns: int) -> None:
        # CiA 301: a PDO of the wrong length -> EMCY 0x8210 / 0x8220, a SYNC -> 0x8240
        if not isinstance(error, FrameLengthError) or frame.is_extended:
            return
        if frame.can_id == _SYNC:
            self.send_emcy(EmcyCode.SYNC_LENGTH)
        elif frame.can_id == _RPDO1 and self.node_id == NodeId.DRIVE:
            self.send_emcy(EmcyCode.PDO_LENGTH if error.got < error.expected
                           else EmcyCode.PDO_LENGTH_EXCEEDED)

    def on_service(self, frame: Frame, now_ns: int) -> None:
        """A frame that is neither SYNC nor PDO: SDO request or NMT command."""
        if frame.can_id == SDO_RX_BASE + self.node_id:
            self.on_sdo(frame.data, now_ns)
        else:
            self.handle_nmt(frame.data)

    def handle_nmt(self, data: bytes) -> None:
        command, target = decode_nmt(data)
        if target not in (0, self.node_id):
            return
        if command == NmtCommand.START:
            self.nmt_state = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.nmt_state = NmtState.STOPPED
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self.nmt_state = NmtState.PRE_OPERATIONAL
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            application = command == NmtCommand.RESET_NODE
            self.reset_dictionary(application=application)
            self.send_heartbeat(NmtState.BOOT_UP)  # CiA 301 boot-up, then Pre-operational
            self.nmt_state = NmtState.PRE_OPERATIONAL
            self.arm_heartbeat(self.port.now_ns())


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled: see rig.compiled
class SimulatedDrive(_CanOpenDevice):
    """Servo drive + belt: torque in, cart force out; position/velocity from the motor encoder."""

    name = "drive"
    node_id = int(NodeId.DRIVE)
    accepts = frozenset({_SYNC, _NMT, _RPDO1, _CONTROLLER_HB, SDO_RX_BASE + NodeId.DRIVE})
    eds_path = DRIVE_EDS_PATH

    def __init__(self, rig: RigConfig, plant: PlantAccess) -> None:
        super().__init__(rig)
        self.plant = plant
        self.power = PowerStateMachine()
        self.power.initialise()
        s = rig.scaling
        self._raw: RawScale = s.raw  # the conversions, native calls (with 0x6072 / 0x6076)
        self._torque = 0  # torque actual, per mille
        self._latched: int | None = None  # target waiting for the next SYNC (apply_at_sync)
        self.commands = 0
        self.heartbeat_lost = False
        # Consumers (rig.canopen.supervision), checked every control period by "watchdog".
        period = rig.control_period_ns
        self._hb_watch = Watchdog(rig.heartbeat_timeout_ns)
        self._rpdo_watch = Watchdog(rig.rpdo_timeout_periods * period)
        self._sync_watch = Watchdog(rig.sync_timeout_periods * period)
        self._limited = False  # the last target torque was cut at 0x6072
        #: RPDO1 payloads the drive applied (checked against what the controller sent).
        self.applied: dict[bytes, int] = {}  # counted, a dict as ControllerNode.sent
        self.safe_stops: list[dict[str, object]] = []
        # what the TPDOs send, sampled at SYNC: statusword, cart position and velocity
        # (increments, /s), torque actual (per mille)
        self.sampled = {(0x6041, 0): 0, (0x6064, 0): 1, (0x606C, 0): 2, (0x6077, 0): 3}
        self.samples = [0, 0, 0, 0]
        self._scaling = s  # with 0x6072 / 0x6076 as written
        self.cst_selected = True  # 0x6060 = 10
        self._hb_watched = True  # 0x1016.1 non-zero
        device_od.wire_drive(self)

    @property
    def heartbeat_timeout_ns(self) -> int:
        """The controller heartbeat's consumer time (0x1016.1), ns; 0: not watched."""
        return self._hb_watch.timeout_ns if self._hb_watched else 0

    @heartbeat_timeout_ns.setter
    def heartbeat_timeout_ns(self, timeout_ns: int) -> None:
        self._hb_watched = timeout_ns > 0
        if timeout_ns > 0:
            self._hb_watch.timeout_ns = timeout_ns
        else:
            self._hb_watch.disarm()

    def start(self, now_ns: int) -> None:
        super().start(now_ns)
        self.port.arm_timer(now_ns + self.rig.control_period_ns, "watchdog")

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        cid = frame.can_id
        if cid == _SYNC:
            if frame.data:
                raise FrameLengthError(f"SYNC with {len(frame.data)} data bytes",
                                       expected=0, got=len(frame.data))
            if self.nmt_state != NmtState.OPERATIONAL:
                return
            self._sync_watch.seen(now_ns)
            if self._latched is not None:
                self._apply(self._latched)
                self._latched = None
            x, _, _, dx, _, _ = self.plant.plant_state()
            self.power.internal_limit_active = self._limited or self.plant.at_limit()
            raw, samples = self._raw, self.samples
            samples[0] = self.power.statusword
            samples[1] = raw.cart_position_to_increments(x)
            samples[2] = raw.cart_velocity_to_increments(dx)
            samples[3] = self._torque
            self.send_tpdos()  # 0x1A00/0x1A01 mappings: statusword, position; velocity, torque
        elif cid == _RPDO1:
            if self.nmt_state != NmtState.OPERATIONAL:  # CiA 301: no PDOs outside Operational
                self.reject(frame, "PDO outside Operational", now_ns)
                return
            # 0x1600 mapping: controlword, then target torque (device_od.wire_drive's hooks)
            if self.receive_rpdo(cid, frame.data):
                self.commands += 1
                applied = self.applied
                applied[frame.data] = applied.get(frame.data, 0) + 1
                self._rpdo_watch.seen(now_ns)
        elif cid == _CONTROLLER_HB:
            decode_heartbeat_state(frame.data)  # a corrupted one is refused, not "alive"
            if self._hb_watch.seen(now_ns):
                self.port.event(self.name, "recovered", {"lost": "controller heartbeat"})
        else:
            before = self.nmt_state
            self.on_service(frame, now_ns)
            if before == NmtState.OPERATIONAL and self.nmt_state != NmtState.OPERATIONAL:
                # 0x6007 abort connection option 3: quick stop; EMCY where NMT allows it
                self._rpdo_watch.disarm()
                self._sync_watch.disarm()
                self._safe_stop(f"NMT {self.nmt_state.name}", EmcyCode.COMMUNICATION, now_ns,
                                now_ns)

    def power_controlword(self, controlword: int) -> None:
        """0x6040 written (RPDO or SDO)."""
        power = self.power
        power.apply_controlword(controlword)
        if power.quick_stop_active:  # torque off at once: the "ramp" is complete
            self._apply(0)
            power.quick_stop_complete()

    def target_torque(self, target: int) -> None:
        """0x6071 written (RPDO or SDO): latched to the next SYNC (RPDO1 types 0..240)."""
        if self.rpdo_synchronous(_RPDO1):
            self._latched = target
        else:
            self._apply(target)

    def _apply(self, target_permille: int) -> None:
        if self.power.torque_enabled and self.cst_selected:
            torque = self._raw.saturate_torque_permille(target_permille)
            self._limited = torque != target_permille
        else:
            torque = 0
        if torque != self._torque:
            self._torque = torque
            self.plant.set_force(self._raw.torque_permille_to_force(torque))

    def on_timer(self, tag: str, now_ns: int) -> None:
        if tag != "watchdog":
            super().on_timer(tag, now_ns)
            return
        watches = ((self._hb_watch, "controller heartbeat", EmcyCode.HEARTBEAT),
                   (self._rpdo_watch, "RPDO1", EmcyCode.RPDO_TIMEOUT),
                   (self._sync_watch, "SYNC", EmcyCode.COMMUNICATION))
        for watch, what, code in watches[0 if self._hb_watched else 1:]:
            if watch.expired(now_ns):
                if watch is self._hb_watch:
                    self.heartbeat_lost = True
                since = watch.lost_since_ns if watch.lost_since_ns is not None else now_ns
                self._safe_stop(f"{what} lost", code, since, now_ns)
        self.port.arm_timer(now_ns + self.rig.control_period_ns, "watchdog")

    def _safe_stop(self, cause: str, code: int, since_ns: int, now_ns: int) -> None:
        """Take the torque off (quick stop) and send EMCY ``code``, if the torque was on.

        ``since_ns`` is when the cause began (the last message seen before a loss), ns.
        """
        was = self.power.state
        acted = was in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)
        if acted:
            self.send_emcy(code)
            self.power.quick_stop()
            self._apply(0)
            self.power.quick_stop_complete()
        periods = (now_ns - since_ns) / self.rig.control_period_ns
        record: dict[str, object] = {"cause": cause, "t_ns": now_ns, "since_ns": since_ns,
                                     "periods": periods}
        if acted:  # torque was on: a safe stop; else only the loss is worth an event
            record["emcy"] = f"0x{code:04X}"
            self.safe_stops.append(record)
        self.port.event(self.name, "safe stop" if acted else "lost", record)

    def summary(self) -> dict[str, object]:
        return {"drive_commands": self.commands, "drive_state": self.power.state.name,
                "heartbeat_lost": self.heartbeat_lost, "rejected": dict(self.rejected),
                "emcy_sent": {f"0x{c:04X}": n for c, n in self.emcy_sent.items()},
                "safe_stops": list(self.safe_stops),
                "heartbeat_losses": self._hb_watch.losses,
                "heartbeat_recoveries": self._hb_watch.recoveries}


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled: see rig.compiled
class SimulatedEncoder(_CanOpenDevice):
    """A joint encoder: angle and speed in counts, sampled at SYNC.

    The upper encoder sits on the joint between the links, so with ``upper_encoder =
    "relative"`` it measures theta2 - theta1, as a real one would.
    """

    eds_path = ENCODER_EDS_PATH

    def __init__(self, rig: RigConfig, plant: PlantAccess, *, upper: bool,
                 sim: SimConfig | None = None) -> None:
        self.node_id = int(NodeId.ENC_UPPER if upper else NodeId.ENC_LOWER)
        self.name = "encoder_upper" if upper else "encoder_lower"
        self.accepts = frozenset({_SYNC, _NMT, SDO_RX_BASE + self.node_id})
        super().__init__(rig)
        self.plant = plant
        self._upper = upper
        self._relative = upper and rig.upper_encoder == "relative"
        s = rig.scaling
        self._raw: RawScale = s.raw  # the conversions, native calls
        self._noise = sim.encoder_noise_counts if sim is not None else 0.0
        # one stream per node, derived from the run's seed: reproducible and independent
        self._rng = random.Random(f"{rig.seed}:{self.name}")
        # what the TPDO sends, sampled at SYNC: position (counts), speed (counts/s)
        self.sampled = {(0x6004, 0): 0, (0x6030, 1): 1}
        self.samples = [0, 0]
        device_od.wire_encoder(self)

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        if frame.can_id != _SYNC:
            self.on_service(frame, now_ns)
            return
        if frame.data:
            raise FrameLengthError(f"SYNC with {len(frame.data)} data bytes",
                                   expected=0, got=len(frame.data))
        if self.nmt_state != NmtState.OPERATIONAL:
            return
        _, th1, th2, _, w1, w2 = self.plant.plant_state()
        if self._upper:
            angle, rate = (th2 - th1, w2 - w1) if self._relative else (th2, w2)
        else:
            angle, rate = th1, w1
        if self._noise:
            angle += self._rng.gauss(0.0, self._noise) / self.rig.scaling.angle_counts_per_rev \
                * 6.283185307179586
        raw, samples = self._raw, self.samples
        samples[0] = raw.angle_to_counts(angle)
        samples[1] = raw.angular_velocity_to_counts(rate)
        self.send_tpdos()  # 0x1A00 mapping: position value 0x6004, speed 0x6030.1

    def summary(self) -> dict[str, object]:
        return {"rejected": dict(self.rejected),
                "emcy_sent": {f"0x{c:04X}": n for c, n in self.emcy_sent.items()}}
