"""Plant re-simulation: drive a fresh plant FMU with a log's recorded commands and compare its
trajectory with the logged ``/plant/state``.

The commands reach the plant as they did in the run: the recorded frames that the simulated
drive and encoders accept (SYNC, NMT, the drive's RPDO1, the controller's heartbeat) are
delivered to fresh :class:`SimulatedDrive` / :class:`SimulatedEncoder` nodes at their recorded
rx times, on a :class:`VirtualTimeMaster` around the fresh plant, started when the run's were
(the log's ``plant_start``: a real-time run's devices start with its runner, before the
plant). So the drive's own logic (its CiA 402 state, torque saturation, the watchdog on its
timer grid) turns them into forces, and the master steps the FMU to exactly the instants
the original run did (each SYNC sample, each force change): with the same FMU the
trajectory comes back bit for bit, and a difference measures a different FMU or plant
parameters. The frames the nodes send go nowhere: nothing listens.

A frame that reached a real-time plant side after its plant had passed the frame's rx time
acted where the plant was (cosim.realtime.plant_side); its ``plant_ahead`` event on
``/events`` says how much later, and the frame is delivered then here too.

The recorded ``force_n`` of each state is compared too: it checks the force schedule.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from cosim.devices.nodes import SimulatedDrive, SimulatedEncoder
from cosim.plant.fmu_plant import Plant, plant_for
from cosim.sim_config import sim_config_of
from cosim.virtual.episode import start_state
from cosim.virtual.master import VirtualTimeMaster
from rig.bus.frames import TimedFrame
from rig.errors import LogFormatError
from rig.logs.events import PLANT_AHEAD
from rig.logs.reader import read_events, read_frames, read_topic
from rig.logs.run_config import read_logged_config
from rig.logs.writer import TOPIC_STATE
from rig.plant_params import PlantParams
from rig.plant_state import STATE_NAMES

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class PlantResimReport:
    """Largest |re-simulated - recorded| of each state (SI units: m, rad, m/s, rad/s) and of
    the force (N) over ``states`` compared plant states; ``worst_t_ns`` is where the largest
    state deviation (in any field) happened."""

    states: int
    max_deviation: dict[str, float]
    max_force_deviation_n: float
    worst_t_ns: int
    fmu_matches_log: bool  # the FMU's sha256 is the one the log's provenance names

    @property
    def max_state_deviation(self) -> float:
        return max(self.max_deviation.values(), default=0.0)

    def describe(self) -> str:
        fields = ", ".join(f"{k} {v:.3g}" for k, v in self.max_deviation.items())
        same = "the run's FMU" if self.fmu_matches_log else "another FMU than the run's"
        head = f"plant re-simulated over {self.states} states with {same}"
        force = f"force {self.max_force_deviation_n:.3g} N"
        if self.max_state_deviation == 0.0:
            return f"{head}: trajectory identical, bit for bit; {force}"
        return (f"{head}: max deviation {self.max_state_deviation:.3g} at "
                f"t={self.worst_t_ns / 1e9:.3f} s ({fields}); {force}")


class FrameFeed:
    """Delivers recorded frames (those with an ID in ``wanted``) through the master's bus at
    their recorded rx times, one scheduled at a time; call :meth:`next` once to begin.

    ``acted_at`` maps the rx time of a frame that found the real-time plant past it to the
    time the plant acted on it (:func:`plant_ahead_times`): it is delivered then instead."""

    def __init__(self, master: VirtualTimeMaster, frames: Iterator[TimedFrame],
                 wanted: frozenset[int], acted_at: Mapping[int, int] | None = None) -> None:
        self._master, self._frames, self._wanted = master, frames, wanted
        self._acted_at = acted_at or {}

    def next(self) -> None:
        for tf in self._frames:
            if tf.frame.can_id in self._wanted:
                at = self._acted_at.get(tf.rx_ns, tf.rx_ns)
                self._master.schedule(at, self._deliver, tf)
                return

    def _deliver(self, tf: TimedFrame) -> None:
        self._master.bus.deliver(tf.frame, tf.sender, tf.tx_ns, tf.rx_ns)
        self.next()


def plant_ahead_times(path: PathLike, origin_ns: int) -> dict[int, int]:
    """rx time -> the time the plant acted on it, of each event of the run logged at ``path``
    that found its real-time plant past it (``plant_ahead``), on the plant's clock (log time
    less ``origin_ns``)."""
    acted: dict[int, int] = {}
    for t_ns, ev in read_events(path):
        if ev.get("kind") != PLANT_AHEAD:
            continue
        try:
            acted[t_ns - origin_ns] = t_ns - origin_ns + int(ev["ahead_ns"])
        except (KeyError, TypeError, ValueError) as exc:
            raise LogFormatError(f"{os.fspath(path)}: a {PLANT_AHEAD} event at {t_ns} ns "
                                 f"lacks its ahead_ns: {exc}") from exc
    return acted


def _initial_state(episode: dict[str, Any]) -> tuple[float, ...]:
    try:
        return start_state(float(episode.get("x0_m", 0.0)), float(episode["theta1_deg"]),
                           float(episode["theta2_deg"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise LogFormatError(f"the log's episode has no usable start state: {exc}") from exc


class _ForceLog:
    """The drive's PlantAccess: the master's, keeping each force change (t_ns, N)."""

    def __init__(self, master: VirtualTimeMaster) -> None:
        self._master = master
        self.changes: list[tuple[int, float]] = []

    def plant_state(self) -> tuple[float, float, float, float, float, float]:
        return self._master.plant_state()

    def at_limit(self) -> bool:
        return self._master.at_limit()

    def set_force(self, force_n: float) -> None:
        self.changes.append((self._master.now, force_n))
        self._master.set_force(force_n)


def resimulate_plant(path: PathLike, *, plant: Plant | None = None,
                     params: PlantParams | None = None) -> PlantResimReport:
    """Re-run the plant of the rig run logged at ``path`` (on ``plant``, else a fresh FMI 2
    plant) with the log's parameters, or ``params``, and compare with ``/plant/state``."""
    from cosim.plant.fmu_build import sha256

    logged = read_logged_config(path)
    logged.require_whole_run()
    logged_params, episode = logged.require_plant()
    origin = logged.plant_origin_ns  # plant time = log time - origin (0 in virtual time)
    recorded = [(t - origin, msg) for t, msg in read_topic(path, TOPIC_STATE)]
    if not recorded:
        raise LogFormatError(f"{os.fspath(path)} has no {TOPIC_STATE} messages to compare")
    sim = sim_config_of(logged)
    with plant_for(plant, sim.plant_step_ns) as plant:
        plant.start(params or logged_params, _initial_state(episode))
        trajectory: dict[int, tuple[float, ...]] = {}

        def keep(t_ns: int, s: tuple[float, ...]) -> None:
            trajectory[t_ns] = s

        # the devices start when they did (their timers' grid: the drive's watchdog acts on
        # it), which in a real-time run is before the plant's t = 0
        nodes_start = min(logged.plant_nodes_start_ns - origin, 0)
        master = VirtualTimeMaster(plant, logged.rig, sim, observer=keep, start_ns=nodes_start)
        forces = _ForceLog(master)
        nodes = [SimulatedDrive(logged.rig, forces),
                 SimulatedEncoder(logged.rig, master, upper=False, sim=sim),
                 SimulatedEncoder(logged.rig, master, upper=True, sim=sim)]
        master.add_nodes(nodes)
        frames = (tf._replace(tx_ns=tf.tx_ns - origin, rx_ns=tf.rx_ns - origin)
                  for tf in read_frames(path))
        FrameFeed(master, frames, frozenset().union(*(n.accepts for n in nodes)),
                  plant_ahead_times(path, origin)).next()
        if nodes_start < 0:
            master.run_until(lambda: False, 0)  # what came before the plant started
        master.run(recorded[-1][0])
        return _compare(recorded, trajectory, forces.changes,
                        sha256(plant.path) == logged.fmu_sha256)


def _worse(d: float, worst: float) -> bool:
    """NaN (a state that went non-finite) is the worst deviation, and the first one stays."""
    return not math.isnan(worst) and (math.isnan(d) or d > worst)


def _compare(recorded: list[tuple[int, dict[str, Any]]],
             trajectory: dict[int, tuple[float, ...]], changes: list[tuple[int, float]],
             same_fmu: bool) -> PlantResimReport:
    worst = dict.fromkeys(STATE_NAMES, 0.0)
    worst_any, worst_t, worst_f = 0.0, 0, 0.0
    force, i = 0.0, 0
    for t_ns, msg in recorded:
        s = trajectory.get(t_ns)
        if s is None:
            raise LogFormatError(f"a recorded plant state at t={t_ns} ns lies off the plant's "
                                 "communication grid")
        for name, value in zip(STATE_NAMES, s, strict=True):
            d = abs(value - float(msg[name]))
            if _worse(d, worst[name]):
                worst[name] = d
            if _worse(d, worst_any):
                worst_any, worst_t = d, t_ns
        # A state at t is logged before the events at t run: forces set before t count.
        while i < len(changes) and changes[i][0] < t_ns:
            force = changes[i][1]
            i += 1
        d = abs(force - float(msg["force_n"]))
        worst_f = d if _worse(d, worst_f) else worst_f
    return PlantResimReport(len(recorded), worst, worst_f, worst_t, same_fmu)
