"""One closed-loop episode on the virtual-time rig: plant FMU, drive, encoders, controller, bus.

``run_episode`` is what ``dip-rig simulate`` and the tuner call. It reuses a loaded Plant when
given one (episodes are cheap; loading an FMU is not), writes the MCAP log when asked, and
returns an :class:`EpisodeResult` whose numbers come from the run itself.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from cosim.devices.nodes import SimulatedDrive, SimulatedEncoder
from cosim.plant.fmu_build import sha256
from cosim.plant.fmu_plant import Plant, plant_for, track_end_m
from cosim.sim_config import SimConfig
from cosim.virtual.master import RunStats, VirtualTimeMaster
from cosim.virtual.watch import DEG, PRUNED, EpisodeWatch
from rig.bus.faults import with_faults
from rig.control.controller import ControllerNode
from rig.control.supervision import safety_report
from rig.errors import ConfigError
from rig.logs.loop_delay import measure_loop_delays
from rig.logs.run_meta import START_EPOCH_KEY, library_versions
from rig.logs.writer import RunLogWriter
from rig.plant_params import PlantParams
from rig.rig_config import NS, ControllerConfig, RigConfig, seconds_to_ns

if TYPE_CHECKING:  # the bring-up (and the canopen library) only for the runs that ask
    from cosim.virtual.bringup import VirtualBringup


def start_state(x0_m: float, theta1_deg: float, theta2_deg: float) -> tuple[float, ...]:
    """The plant's start state: cart at ``x0_m``, the links tilted (degrees), all at rest."""
    return (x0_m, theta1_deg * DEG, theta2_deg * DEG, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PlantRunConfig:
    """What a run does to the plant and how it is judged: start tilt (deg), duration (s), when
    it counts as fallen or as held. The plant side of a real-time run needs only this."""

    rig: RigConfig = field(default_factory=RigConfig)
    sim: SimConfig = field(default_factory=SimConfig)  # plant step, sensor noise
    params: PlantParams = field(default_factory=PlantParams)
    duration_s: float = 10.0
    theta1_deg: float = 3.0
    theta2_deg: float = 3.0
    x0_m: float = 0.0
    fall_angle_deg: float = 30.0  # either link beyond this: fallen, the episode ends
    hold_angle_deg: float = 0.5  # "held upright": both links within this over the last second
    hold_cart_m: float = 0.05  # and the cart within this of the origin

    def __post_init__(self) -> None:
        self.sim.check(self.rig)
        if not self.duration_s > 0:
            raise ConfigError(f"duration must be positive, got {self.duration_s}")
        # finite and within range (inf would run forever and leave no finished log)
        duration_ns = seconds_to_ns(self.duration_s, "duration")
        if duration_ns < self.rig.control_period_ns:
            raise ConfigError(f"duration {self.duration_s:g} s is shorter than one control "
                              f"period ({self.rig.control_period_ns / NS:g} s)")
        for name in ("theta1_deg", "theta2_deg"):
            if not abs(getattr(self, name)) < self.fall_angle_deg:
                raise ConfigError(f"{name} must be within the fall angle "
                                  f"({self.fall_angle_deg} deg)")
        if not abs(self.x0_m) < self.params.track_limit:
            raise ConfigError("the cart must start inside the track")

    def initial_state(self) -> tuple[float, ...]:
        return start_state(self.x0_m, self.theta1_deg, self.theta2_deg)

    def episode_fields(self) -> dict[str, object]:
        """The run's own fields (duration, tilt, limits), without rig, sim, params and
        controller."""
        return {k: v for k, v in asdict(self).items()
                if k not in ("rig", "sim", "controller", "params")}


@dataclass(frozen=True)
class EpisodeConfig(PlantRunConfig):
    """An episode: a plant run closed by the controller."""

    controller: ControllerConfig = field(kw_only=True)


@dataclass
class EpisodeResult:
    stabilized: bool
    fell: bool
    fall_time_s: float | None
    stop_reason: str | None
    ise: float
    max_theta1_deg: float
    max_theta2_deg: float
    max_cart_m: float
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    frames: int
    bus_load: float
    controller: dict[str, object]
    drive: dict[str, object]
    loop_delay: dict[str, dict[str, float]] | None = None
    log_path: str | None = None
    safety: dict[str, object] = field(default_factory=dict)  # rig.control.supervision
    pruned: bool = False  # stopped when the ISE passed ``ise_bound`` (run_episode)
    bringup: dict[str, object] | None = None  # run_episode's bring-up: what it did, when

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def episode_watch(cfg: PlantRunConfig, on_progress: Callable[[float], None] | None,
                  step_ns: int, ise_bound: float | None = None) -> EpisodeWatch:
    """The watch that judges a run of ``cfg`` on a plant grid of ``step_ns`` (ns)."""
    return EpisodeWatch(fall_angle_deg=cfg.fall_angle_deg, duration_s=cfg.duration_s,
                        track_end_m=track_end_m(cfg.params.track_limit), step_ns=step_ns,
                        on_progress=on_progress, ise_bound=ise_bound)


def provenance(plant: Plant) -> dict[str, str]:
    return {"fmu_path": str(plant.path), "fmu_sha256": sha256(plant.path),
            "fmi_version": str(plant.fmi_version), **library_versions()}


def config_record(run: PlantRunConfig | None, controller: ControllerConfig | None, rig: RigConfig,
                  **extra: str) -> dict[str, str]:
    """The ``config`` metadata record of a run log (rig.logs.run_config reads it back)."""
    record = {"rig": rig.as_json()}
    if controller is not None:
        record["controller"] = controller.as_json()
    if run is not None:
        record["sim"] = run.sim.as_json()
        record["plant"] = json.dumps(run.params.as_dict(), sort_keys=True)
        record["episode"] = json.dumps(run.episode_fields(), sort_keys=True)
    return {**record, **extra}


def run_episode(cfg: EpisodeConfig, *, plant: Plant | None = None, log_path: Path | None = None,
                on_progress: Callable[[float], None] | None = None,
                chunk_size: int = 64 * 1024, measure_delay: bool = True,
                controller_node: ControllerNode | None = None,
                start_epoch_ns: int | None = None,
                ise_bound: float | None = None,
                bringup: VirtualBringup | None = None) -> EpisodeResult:
    """Run one episode; with ``log_path``, log every frame, signal and plant state to MCAP.

    With ``bringup``, the devices are first brought up over SDO as ``dip-rig control`` does
    (cosim.virtual.bringup, logged like every frame); the controller and the plant then start
    on the devices' timer grid after it (the log's ``plant_start``), and the episode's times
    (duration, fall time) count from there. Without (the tuner's episodes), the devices run
    on their configured defaults, which are what the bring-up writes.

    With ``ise_bound``, the episode stops at the first plant step whose running ISE exceeds it
    (unless a fall ends it there): the result is then ``pruned``, its ``ise`` the ISE so far.

    With a log and ``measure_delay``, the loop delay is then measured from the log's frames.
    ``controller_node`` (fresh, not yet attached, built for ``cfg.rig``) replaces the plain
    ControllerNode, so another control law runs on the bus exactly as the default one does;
    its own config is then what runs and what is logged. ``start_epoch_ns`` (Unix ns,
    default: now) is logged as the run's start (``clock.start_epoch_ns``) for exports to date
    the frames; the log's times stay run time from 0.
    """
    controller = controller_node or ControllerNode(cfg.rig, cfg.controller)
    if controller.rig != cfg.rig:
        raise ConfigError("the controller node was built for another rig configuration")
    with plant_for(plant, cfg.sim.plant_step_ns) as plant:
        # ros1 plant states and signals: exact doubles, 2.5-4x cheaper than JSON, and Foxglove
        # decodes them; the frames stay JSON (can_msgs/Frame, as DESIGN.md has them)
        log = (RunLogWriter(log_path, chunk_size=chunk_size, state_encoding="ros1",
                            signal_encoding="ros1") if log_path else None)
        try:
            plant.start(cfg.params, cfg.initial_state())
            if log is not None:
                node_class = f"{type(controller).__module__}.{type(controller).__qualname__}"
                log.metadata("config", config_record(cfg, controller.config, cfg.rig,
                                                     clock="virtual",
                                                     delay_made_by="virtual bus model",
                                                     controller_node=node_class,
                                                     **{START_EPOCH_KEY: str(
                                                         time.time_ns() if start_epoch_ns is None
                                                         else start_epoch_ns)}))
                log.metadata("provenance", provenance(plant))
            watch = episode_watch(cfg, on_progress, cfg.sim.plant_step_ns, ise_bound)
            master = VirtualTimeMaster(plant, cfg.rig, cfg.sim, log=log, observer=watch)
            drive = SimulatedDrive(cfg.rig, master)
            devices = [drive, SimulatedEncoder(cfg.rig, master, upper=False, sim=cfg.sim),
                       SimulatedEncoder(cfg.rig, master, upper=True, sim=cfg.sim),
                       controller]
            # faults act from the loop's NMT START on (rig.bus.faults), after any bring-up
            nodes, faults = with_faults(devices, cfg.rig)
            brought_up = None
            if bringup is not None:  # the devices first; the controller (and faults) after
                master.add_nodes(nodes[:3])
                brought_up = _bring_up(master, cfg.rig, bringup, log)
                master.add_nodes(nodes[3:])
            else:
                master.add_nodes(nodes)
            started = time.perf_counter()  # the real-time factor: the loop's
            stats = master.run(master.now + seconds_to_ns(cfg.duration_s, "duration"))
            wall = time.perf_counter() - started
            result = episode_result(cfg, stats, watch, wall, controller.summary(), drive.summary())
            result.bringup = brought_up
            if result.fell and master.events is not None and stats.stop_ns is not None:
                master.events.event(stats.stop_ns, "plant", "fall", {"reason": stats.stop_reason})
            result.safety = safety_report({n.name: n.summary() for n in devices}, drive.applied,
                                          controller.sent,
                                          faults.summary() if faults is not None else None)
            if log is not None and log_path is not None:
                result.log_path = str(log_path)
                log.close(result.as_dict())
                log = None
                if measure_delay:
                    from rig.logs.reader import read_frames
                    result.loop_delay = measure_loop_delays(read_frames(log_path)).as_dict()
            return result
        except BaseException as exc:
            if log is not None:  # the log says the run failed, and why
                log.fail(exc)
            raise
        finally:
            if log is not None:
                log.close({"error": "the run ended with an exception"})


def _bring_up(master: VirtualTimeMaster, rig: RigConfig, options: VirtualBringup,
              log: RunLogWriter | None) -> dict[str, object]:
    """The bring-up on ``master``; its report (what was written, when the loop starts)."""
    from cosim.virtual.bringup import bring_up_virtual

    began = time.perf_counter()
    report, start_ns = bring_up_virtual(master, rig, options)
    if report.scaling is not None and report.scaling != rig.scaling:
        raise ConfigError("the simulated drive reported another scaling than the rig's: "
                          f"{'; '.join(report.adopted)}")
    if log is not None:
        log.metadata("plant_start", {"origin_ns": str(start_ns), "nodes_started_ns": "0"})
    return {**report.as_dict(), "loop_start_s": start_ns / NS,
            "wall_time_s": time.perf_counter() - began}


def episode_result(cfg: PlantRunConfig, stats: RunStats, watch: EpisodeWatch, wall: float,
                   controller: dict[str, object], drive: dict[str, object]) -> EpisodeResult:
    """Judge a run from its stats and watch; ``wall`` in s, the summaries of the nodes.
    Times count from the plant's start (``stats.plant_start_ns``: after a bring-up)."""
    start = stats.plant_start_ns
    sim = (stats.end_ns - start) * 1e-9
    pruned = stats.stop_reason == PRUNED
    fell = stats.stop_reason is not None and not pruned
    hold = cfg.hold_angle_deg * DEG
    tail = watch.tail
    stabilized = (not fell and watch.tail_steps > 0 and sim >= cfg.duration_s - 1e-9
                  and tail[1] < hold
                  and tail[2] < hold and tail[0] < cfg.hold_cart_m)
    return EpisodeResult(
        stabilized=stabilized, fell=fell,
        fall_time_s=((stats.stop_ns if stats.stop_ns is not None else stats.end_ns) - start)
        * 1e-9 if fell else None,
        stop_reason=stats.stop_reason, ise=watch.ise,
        max_theta1_deg=watch.peak[1] / DEG, max_theta2_deg=watch.peak[2] / DEG,
        max_cart_m=watch.peak[0], sim_time_s=sim, wall_time_s=wall,
        real_time_factor=sim / wall if wall > 0 else float("inf"), frames=stats.frames,
        bus_load=stats.bus_busy_ns / (stats.end_ns - start) if stats.end_ns > start else 0.0,
        controller=controller, drive=drive, pruned=pruned)
