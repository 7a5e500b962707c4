"""Plant re-simulation of a log without plant states: the feedback it predicts against the
feedback the log holds.

A controller's own log (``dip-rig control`` against a real drive, or against the simulated
one in another process) has no ``/plant/state``: the plant is what the drive and encoders
reported. So the check here drives the plant FMU with the recorded commands, as
cosim.plant.resim does (the recorded SYNC, NMT, RPDO1, heartbeat and SDO frames delivered at
their recorded rx times to a fresh :class:`SimulatedDrive` and two :class:`SimulatedEncoder`,
so the drive's CiA 402 state machine, torque latching and saturation turn them into forces),
and compares each TPDO these simulated devices send with the logged TPDO that answered the
same SYNC, value for value. Which SYNC a logged frame answered, the log of one recorder does
not say (a foreign frame has no tx time): each device answers every SYNC once and its frames
arrive in order, so the logged frames of each ID are matched in order to the SYNCs the
simulated device answers, however late each came (a stalled process sends late, a stalled
controller sends SYNCs close together); one received before its SYNC cannot answer it and
counts as a frame the device did not send. A frame the recorder lost shifts its ID's
matching by one SYNC (a CAN frame reaches every node or none: the controller missed it too).

The start state is not in such a log, and the pendulum is unstable (open-loop poles up to
about +10 /s, ``dip-rig model``): a re-simulation from a start rebuilt from whole counts
(half a count of angle is 1.9e-4 rad) would leave the log within half a second however good
the model. So the plant is restarted from the logged feedback every ``horizon_ns`` (at the
first SYNC answered after the horizon, from the values of the feedback set that answered it)
and the feedback it predicts is compared over the horizon that follows: the error a signal
may show is the model's error over one horizon, plus what half a count at the restart grows
to. The feedback sets at the restarts agree by construction and are not counted.

Per signal (the drive's position, velocity and torque, each encoder's position and speed, in
the raw units on the bus; the drive's CiA 402 state from its statusword) the report has the
largest difference and when, how many differ by more than the tolerance and the first time
one did. A logged feedback frame the simulated devices do not send is a difference too, and
so is one they send that the log lacks, but at its end (in flight when the log ended).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from cosim.devices.nodes import SimulatedDrive, SimulatedEncoder
from cosim.plant.fmu_plant import Plant, plant_for
from cosim.plant.resim import FrameFeed
from cosim.sim_config import sim_config_of
from cosim.virtual.master import VirtualTimeMaster
from rig.bus.frames import Frame, TimedFrame
from rig.bus.node import Interposed, Node, NodePort
from rig.canopen.cia402 import State, state_from_statusword
from rig.canopen.protocol import (
    CobId,
    decode_drive_tpdo1,
    decode_drive_tpdo2,
    decode_encoder_tpdo1,
)
from rig.errors import ConfigError, LogFormatError, ProtocolError
from rig.logs.reader import read_frames
from rig.logs.run_config import read_logged_config
from rig.plant_params import PlantParams
from rig.rig_config import FEEDBACK_IDS, NS, RigConfig

PathLike = str | os.PathLike[str]

_TPDO1, _TPDO2 = int(CobId.DRIVE_TPDO1), int(CobId.DRIVE_TPDO2)
_LOWER, _UPPER = int(CobId.ENC_LOWER_TPDO1), int(CobId.ENC_UPPER_TPDO1)
_SYNC = int(CobId.SYNC)

#: The compared signals: name, unit on the bus, CAN ID and place in that TPDO's values.
SIGNALS: tuple[tuple[str, str, int, int], ...] = (
    ("drive.state", "CiA 402 state", _TPDO1, 0),
    ("drive.position", "increments", _TPDO1, 1),
    ("drive.velocity", "increments/s", _TPDO2, 0),
    ("drive.torque", "per mille", _TPDO2, 1),
    ("encoder_lower.position", "counts", _LOWER, 0),
    ("encoder_lower.speed", "counts/s", _LOWER, 1),
    ("encoder_upper.position", "counts", _UPPER, 0),
    ("encoder_upper.speed", "counts/s", _UPPER, 1),
)
SIGNAL_NAMES = tuple(name for name, *_ in SIGNALS)

#: Default restart interval: 20 control periods at 5 ms. Over 0.1 s the fastest unstable
#: mode grows by e^(10.4 * 0.1) = 2.8, so half a count at the restart stays under two.
DEFAULT_HORIZON_NS = 100_000_000

#: Default tolerances, raw units. The rig's own noise-free logs (same FMU and parameters:
#: only the restart's rounding differs) show at most 1 count or increment of position and
#: 8 counts/s or increments/s of speed over the default horizon, on a held pendulum, a
#: falling one and with delays (tests/cosim/plant/test_feedback_resim.py); the defaults are
#: four times that. The torque actual: 20 per mille of rated torque, what a real drive's
#: measured torque may differ from its target (the simulated drive's is exact). The drive's
#: CiA 402 state: none in another state. Noisy feedback restarts from a noisy state, and a
#: count of noise grows by about e^(10.4 * horizon): raise the tolerances with it, or
#: shorten the horizon.
DEFAULT_TOLERANCE: Mapping[str, int] = {
    "drive.state": 0, "drive.position": 4, "drive.velocity": 32, "drive.torque": 20,
    "encoder_lower.position": 4, "encoder_lower.speed": 32,
    "encoder_upper.position": 4, "encoder_upper.speed": 32,
}

_DECODE = {_TPDO1: decode_drive_tpdo1, _TPDO2: decode_drive_tpdo2,
           _LOWER: decode_encoder_tpdo1, _UPPER: decode_encoder_tpdo1}


def _values(can_id: int, data: bytes) -> tuple[int | State, int]:
    """The two values of a feedback TPDO, the drive's statusword as its CiA 402 state;
    ProtocolError for one that does not decode."""
    a, b = _DECODE[can_id](data)
    return (state_from_statusword(a), b) if can_id == _TPDO1 else (a, b)


@dataclass
class SignalAgreement:
    """How one signal's re-simulated values agree with the logged ones (raw units;
    ``drive.state``: 0 same CiA 402 state, 1 another); times are the SYNC's rx time, ns."""

    name: str
    unit: str
    tolerance: int
    compared: int = 0
    max_error: int = 0
    worst_t_ns: int | None = None
    beyond: int = 0  # compared values that differ by more than the tolerance
    first_beyond_ns: int | None = None

    @property
    def ok(self) -> bool:
        return self.beyond == 0

    def add(self, error: int, t_ns: int) -> None:
        self.compared += 1
        if error > self.max_error:
            self.max_error, self.worst_t_ns = error, t_ns
        if error > self.tolerance:
            self.beyond += 1
            if self.first_beyond_ns is None:
                self.first_beyond_ns = t_ns

    def describe(self) -> str:
        where = "" if self.worst_t_ns is None else f" at t={self.worst_t_ns / NS:.3f} s"
        if self.name == "drive.state":
            head = f"{self.name:24s} {self.beyond} of {self.compared} in another state"
        else:
            head = (f"{self.name:24s} max |error| {self.max_error} {self.unit}{where}; "
                    f"{self.beyond} of {self.compared} beyond {self.tolerance}")
        first = (f", first at t={self.first_beyond_ns / NS:.3f} s"
                 if self.first_beyond_ns is not None else "")
        return head + first

    def as_dict(self) -> dict[str, object]:
        return {"unit": self.unit, "tolerance": self.tolerance, "compared": self.compared,
                "max_error": self.max_error,
                "worst_t_s": None if self.worst_t_ns is None else self.worst_t_ns / NS,
                "beyond": self.beyond,
                "first_beyond_s": (None if self.first_beyond_ns is None
                                   else self.first_beyond_ns / NS)}


@dataclass(frozen=True)
class FeedbackResimReport:
    """What :func:`resimulate_feedback` compared and found."""

    signals: tuple[SignalAgreement, ...]
    feedback_sets: int  # SYNCs whose re-simulated feedback was compared
    restarts: int  # plant restarts from the logged feedback
    horizon_ns: int
    span_ns: tuple[int, int]  # first and last compared SYNC, log time
    missing: dict[int, int]  # logged feedback frames per CAN ID the devices did not send
    extra: dict[int, int]  # frames per CAN ID the devices sent, the log lacks, before its end
    in_flight: int  # re-simulated frames sent too late to be in the log
    params_from: str  # where the plant parameters came from
    fmu_matches_log: bool | None  # None: the log names no FMU (a real drive's)
    unmatched_first_ns: int | None = None  # the first SYNC a missing or extra frame answers

    @property
    def ok(self) -> bool:
        return (self.feedback_sets > 0 and not any(self.missing.values())
                and not any(self.extra.values()) and all(s.ok for s in self.signals))

    @property
    def first_divergence_ns(self) -> int | None:
        times = [s.first_beyond_ns for s in self.signals if s.first_beyond_ns is not None]
        if self.unmatched_first_ns is not None:
            times.append(self.unmatched_first_ns)
        return min(times, default=None)

    def describe(self) -> str:
        a, b = self.span_ns
        lines = [
            f"no /plant/state in the log: the plant FMU ({self.params_from}) driven by the "
            f"logged commands through a simulated drive, its feedback compared with the "
            f"logged TPDOs: {self.feedback_sets} feedback sets from t={a / NS:.3f} to "
            f"{b / NS:.3f} s, the plant restarted from the logged feedback every "
            f"{self.horizon_ns / NS:g} s ({self.restarts} restarts, not counted)"]
        if self.fmu_matches_log is False:
            lines.append("  (another FMU than the one the log names)")
        lines += [f"  {s.describe()}" for s in self.signals]
        missing, extra = _by_id(self.missing), _by_id(self.extra)
        if missing:
            lines.append(f"  logged feedback frames the simulated devices did not send: "
                         f"{missing}")
        if extra:
            lines.append(f"  feedback frames the simulated devices sent that the log lacks: "
                         f"{extra}")
        if self.in_flight:
            lines.append(f"  {self.in_flight} re-simulated frames sent too late to be in the "
                         "log (in flight at its end)")
        bad = [s.name for s in self.signals if not s.ok]
        bad += (["feedback the devices did not send"] * bool(missing)
                + ["feedback the log lacks"] * bool(extra))
        first = self.first_divergence_ns
        if bad:
            lines.append(f"  differs: {', '.join(bad)}"
                         + (f"; first at t={first / NS:.3f} s" if first is not None else ""))
        return "\n".join(lines)

    def as_dict(self) -> dict[str, object]:
        first = self.first_divergence_ns
        return {"ok": self.ok, "compared": "feedback", "feedback_sets": self.feedback_sets,
                "restarts": self.restarts, "horizon_s": self.horizon_ns / NS,
                "span_s": [t / NS for t in self.span_ns],
                "signals": {s.name: s.as_dict() for s in self.signals},
                "missing": _by_id(self.missing), "extra": _by_id(self.extra),
                "in_flight": self.in_flight, "params_from": self.params_from,
                "fmu_matches_log": self.fmu_matches_log,
                "first_divergence_s": None if first is None else first / NS}


def _by_id(counts: Mapping[int, int]) -> dict[str, int]:
    return {f"0x{cid:03X}": n for cid, n in counts.items() if n}


class _Restart(Node):
    """Sees each SYNC before the devices: restarts the plant from the logged feedback set that
    answered it, once per horizon, while all three devices answer SYNC (Operational)."""

    name = "resim_restart"
    accepts = frozenset({_SYNC})

    def __init__(self, master: VirtualTimeMaster, params: PlantParams,
                 rig: RigConfig, devices: Sequence[SimulatedDrive | SimulatedEncoder],
                 logged: _LoggedFeedback, horizon_ns: int) -> None:
        super().__init__()
        self._master, self._params, self._rig = master, params, rig
        self._devices, self._logged = devices, logged
        self._horizon = horizon_ns
        self._next = 0  # the earliest time of the next restart
        self.restarted_ns: int | None = None  # the last restart
        self.restarts = 0

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        if (frame.data or now_ns < self._next
                or not all(d.operational for d in self._devices)):
            return
        raw: list[int] = []
        for can_id in FEEDBACK_IDS:
            logged = self._logged.peek(can_id, now_ns)
            if logged is None:
                return  # no complete logged set answers this SYNC: try the next one
            try:
                raw += _DECODE[can_id](logged.frame.data)
            except ProtocolError:
                return  # a logged frame that does not decode: compared (and counted) later
        _, position, velocity, _, lower, lower_s, upper, upper_s = raw
        state = self._rig.feedback_state(position, velocity, lower, lower_s, upper, upper_s)
        self._master.restart_plant(self._params, state)  # goes on from the logged state
        self.restarted_ns = now_ns
        self.restarts += 1
        self._next = now_ns + self._horizon


class _Compare:
    """Compares each TPDO a simulated device sends (at the SYNC it answers) with the logged
    frame that answered the same SYNC."""

    def __init__(self, logged: _LoggedFeedback, restart: _Restart,
                 signals: Sequence[SignalAgreement]) -> None:
        self._logged, self._restart = logged, restart
        self._by_id: dict[int, list[tuple[int, SignalAgreement]]] = {}
        for (_, _, can_id, place), agreement in zip(SIGNALS, signals, strict=True):
            self._by_id.setdefault(can_id, []).append((place, agreement))
        self.compared_syncs: set[int] = set()
        self.unlogged: list[tuple[int, int]] = []  # (CAN ID, SYNC ns) of ones the log lacks
        self.lag_ns = 0  # the longest a logged frame came after its SYNC

    def tap(self, frame: Frame, port: NodePort) -> None:
        """A device sends ``frame`` (at the SYNC it answers, for a TPDO): compare, send."""
        port.send(frame)  # to nobody: no node here listens to the devices
        if frame.can_id in self._by_id and not frame.is_extended:
            self._sent(frame, port.now_ns())

    def _sent(self, frame: Frame, sync_ns: int) -> None:
        logged = self._logged.take(frame.can_id, sync_ns)
        if logged is None:
            self.unlogged.append((frame.can_id, sync_ns))
            return
        self.lag_ns = max(self.lag_ns, logged.rx_ns - sync_ns)
        if self._restart.restarted_ns == sync_ns:
            return  # equal by construction
        got = _values(frame.can_id, frame.data)
        try:
            want = _values(frame.can_id, logged.frame.data)
        except ProtocolError:
            want = None
        self.compared_syncs.add(sync_ns)
        for place, agreement in self._by_id[frame.can_id]:
            if want is None:
                agreement.add(agreement.tolerance + 1, sync_ns)
            elif agreement.name == "drive.state":
                agreement.add(int(got[0] != want[0]), sync_ns)
            else:
                agreement.add(abs(got[place] - want[place]), sync_ns)  # type: ignore[operator]


class _LoggedFeedback:
    """The logged feedback frames of each CAN ID in the order received, handed out in the
    order the simulated devices answer SYNC: a device answers each SYNC once, and its frames
    reach the recorder in order, however late (a stalled process sends late; a stalled
    controller sends its SYNCs close together). A logged frame received before a SYNC (plus
    its ID's configured latency) cannot answer it: it answered an earlier SYNC that the
    simulated device did not answer, and is ``skipped``."""

    def __init__(self, frames: Sequence[TimedFrame], rig: RigConfig) -> None:
        self._frames = {cid: [tf for tf in frames if tf.frame.can_id == cid
                              and not tf.frame.is_extended] for cid in FEEDBACK_IDS}
        self._latency = {cid: rig.latency_ns(cid) for cid in FEEDBACK_IDS}
        self._next = dict.fromkeys(FEEDBACK_IDS, 0)
        self.skipped: dict[int, list[int]] = {cid: [] for cid in FEEDBACK_IDS}  # rx, ns

    def peek(self, can_id: int, sync_ns: int) -> TimedFrame | None:
        """The logged frame that answered the SYNC at ``sync_ns``; None when none is left."""
        frames, i = self._frames[can_id], self._next[can_id]
        while i < len(frames) and frames[i].rx_ns < sync_ns + self._latency[can_id]:
            self.skipped[can_id].append(frames[i].rx_ns)
            i += 1
        self._next[can_id] = i
        return frames[i] if i < len(frames) else None

    def take(self, can_id: int, sync_ns: int) -> TimedFrame | None:
        tf = self.peek(can_id, sync_ns)
        if tf is not None:
            self._next[can_id] += 1
        return tf

    def left(self, can_id: int) -> list[int]:
        """rx times of the frames never handed out."""
        return [tf.rx_ns for tf in self._frames[can_id][self._next[can_id]:]]


def resimulate_feedback(path: PathLike, *, plant: Plant | None = None,
                        params: PlantParams | None = None,
                        horizon_ns: int = DEFAULT_HORIZON_NS,
                        tolerance: Mapping[str, int] | None = None) -> FeedbackResimReport:
    """Re-simulate the plant of the log at ``path`` from its commands and compare the feedback
    (see the module docstring). ``params``: the plant's parameters (default: the log's, else
    the rig's defaults); ``tolerance``: per signal (:data:`SIGNAL_NAMES`), raw units, over
    :data:`DEFAULT_TOLERANCE`."""
    from cosim.plant.fmu_build import sha256

    if horizon_ns <= 0:
        raise ConfigError(f"the restart horizon must be positive, got {horizon_ns} ns")
    unknown = set(tolerance or {}) - set(SIGNAL_NAMES)
    if unknown:
        raise ConfigError(f"no signal {sorted(unknown)}; the signals: {', '.join(SIGNAL_NAMES)}")
    limits = {**DEFAULT_TOLERANCE, **(tolerance or {})}
    logged_cfg = read_logged_config(path)
    logged_cfg.require_whole_run()
    frames = sorted(read_frames(path), key=lambda tf: tf.rx_ns)  # as the receivers saw them
    if not any(tf.frame.can_id in FEEDBACK_IDS for tf in frames):
        raise LogFormatError(f"{os.fspath(path)} holds no feedback frames (TPDOs "
                             f"{', '.join(f'0x{c:03X}' for c in FEEDBACK_IDS)}) to compare")
    if params is not None:
        params_from = "the given parameters"
    elif logged_cfg.params is not None:
        params, params_from = logged_cfg.params, "the log's parameters"
    else:
        params, params_from = PlantParams(), "the rig's default parameters: the log has none"
    rig = logged_cfg.rig
    logged = _LoggedFeedback(frames, rig)
    if horizon_ns <= rig.control_period_ns:
        raise ConfigError(f"the restart horizon ({horizon_ns / NS:g} s) must be longer than "
                          f"a control period ({rig.control_period_ns / NS:g} s): a plant "
                          "restarted at every SYNC predicts nothing")
    signals = tuple(SignalAgreement(name, unit, int(limits[name]))
                    for name, unit, _, _ in SIGNALS)
    sim = sim_config_of(logged_cfg)
    with plant_for(plant, sim.plant_step_ns) as plant:
        plant.start(params, (0.0,) * 6)  # at rest until the first restart
        master = VirtualTimeMaster(plant, rig, sim)
        devices: list[SimulatedDrive | SimulatedEncoder] = [
            SimulatedDrive(rig, master), SimulatedEncoder(rig, master, upper=False, sim=sim),
            SimulatedEncoder(rig, master, upper=True, sim=sim)]
        restart = _Restart(master, params, rig, devices, logged, horizon_ns)
        compare = _Compare(logged, restart, signals)
        # the restart sees each SYNC before the devices; what they send goes nowhere
        master.add_nodes([restart, *(Interposed(d, compare.tap) for d in devices)])
        wanted = frozenset().union(*(d.accepts for d in devices))
        FrameFeed(master, iter(frames), wanted).next()
        end = frames[-1].rx_ns
        master.run(end)
        fmu_ok = (sha256(plant.path) == logged_cfg.fmu_sha256 if logged_cfg.fmu_sha256
                  else None)
    # logged frames no simulated one answered, and simulated ones the log lacks, but those
    # whose SYNC came so late that they could have arrived after the feedback's end (twice
    # the longest lag seen, and a period: a stalled process answers late); the feedback ends
    # with its last logged frame: a drive side that ended its run answers no later SYNC
    end = max((tf.rx_ns for tf in frames if tf.frame.can_id in FEEDBACK_IDS
               and not tf.frame.is_extended), default=end)
    unsent = {cid: logged.skipped[cid] + logged.left(cid) for cid in FEEDBACK_IDS}
    missing = {cid: len(times) for cid, times in unsent.items()}
    firsts = [t for times in unsent.values() for t in times]
    extra, in_flight = dict.fromkeys(FEEDBACK_IDS, 0), 0
    for cid, sync in compare.unlogged:
        if sync + 2 * compare.lag_ns + rig.control_period_ns > end:
            in_flight += 1
        else:
            extra[cid] += 1
            firsts.append(sync)
    syncs = sorted(compare.compared_syncs)
    return FeedbackResimReport(
        signals=signals, feedback_sets=len(syncs), restarts=restart.restarts,
        horizon_ns=horizon_ns, span_ns=(syncs[0], syncs[-1]) if syncs else (0, 0),
        missing=missing, extra=extra, in_flight=in_flight, params_from=params_from,
        fmu_matches_log=fmu_ok, unmatched_first_ns=min(firsts, default=None))
