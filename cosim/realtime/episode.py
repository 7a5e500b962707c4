"""A whole episode in real time in one process: both sides' nodes on one runner and one bus.

For buses that only connect objects inside one process (python-can's ``virtual``) and for a
quick check of the real-time path without a second process. The nodes, the plant stepping, the
faults (rig.bus.faults: all of them, as every node runs here) and the verdict are those of the
two-process rig (cosim.realtime.plant_side, rig.realtime.control_side); the result's ``safety``
is the virtual episode's report (rig.control.supervision.safety_report).

Call sequence: ``run_realtime_episode(cfg, bus, log_path=...)`` once -> EpisodeResult (with
``controller`` filled and a ``realtime`` entry in the log's summary).
"""

from __future__ import annotations

from pathlib import Path

from cosim.plant.fmu_plant import Plant
from cosim.realtime.plant_side import PlantSide, log_fall, plant_result
from cosim.virtual.episode import EpisodeConfig, EpisodeResult, config_record, provenance
from rig.bus.config import BusOptions, open_bus
from rig.bus.delay_stage import DelayStage
from rig.bus.faults import with_faults
from rig.control.controller import ControllerNode
from rig.control.supervision import safety_report
from rig.logs.loop_delay import measure_loop_delays
from rig.logs.run_meta import realtime_fields
from rig.realtime.clock import RunClock
from rig.realtime.control_side import NetworkMaster
from rig.realtime.priority import enter_realtime
from rig.realtime.runner import RealTimeRunner, RunnerResult, open_log, stop_on_signals
from rig.rig_config import seconds_to_ns


def run_realtime_episode(cfg: EpisodeConfig, bus: BusOptions, *, log_path: Path | None = None,
                         rt_priority: int = 0) -> tuple[EpisodeResult, RunnerResult]:
    """Run ``cfg`` on ``bus`` in real time in this process; the verdict and the pacing.

    ``rt_priority`` > 0: first ask for SCHED_FIFO and locked memory (rig.realtime.priority):
    for a process of its own, not for one that goes on to other work.
    """
    delay_made_by = bus.delay_made_by(cfg.rig)
    granted = enter_realtime(rt_priority)
    with Plant(step_ns=cfg.sim.plant_step_ns) as plant:
        plant.start(cfg.params, cfg.initial_state())
        with (open_bus(bus) as can_bus,
              open_log(log_path, state_encoding="ros1", signal_encoding="ros1",
                       frame_id=bus.channel) as log):
            clock = RunClock()
            side = PlantSide.build(plant, cfg, log)
            controller, master = ControllerNode(cfg.rig, cfg.controller), NetworkMaster()
            nodes = [*side.nodes, controller, master]
            faulty, faults = with_faults(nodes, cfg.rig)  # --fault: rig.bus.faults
            runner = RealTimeRunner(
                can_bus, faulty, rig=cfg.rig, clock=clock, log=log,
                delay_stage=DelayStage(cfg.rig) if bus.delay_stage else None,
                tick=side.access.tick, period_tag="sync", os_realtime=granted)
            side.wire(runner)
            master.stop_run = runner.request_stop
            if log is not None:
                log.metadata("config", config_record(
                    cfg, cfg.controller, cfg.rig,
                    **realtime_fields(clock, bus, delay_made_by, "both")))
                log.metadata("provenance", provenance(plant))
            # the plant starts on the NMT START at t ~ 0; the session ends it after the duration
            margin = seconds_to_ns(cfg.duration_s + 5.0, "duration")
            with stop_on_signals(runner):
                outcome = runner.run(clock.now_ns() + margin)
            result = plant_result(side.access, outcome, side.drive.summary())
            log_fall(runner, side.access, result)
            result.controller = controller.summary()
            result.safety = safety_report({n.name: n.summary() for n in nodes},
                                          side.drive.applied, controller.sent,
                                          faults.summary() if faults is not None else None)
            if log is not None:
                result.log_path = str(log_path)
                log.close({**result.as_dict(), "realtime": outcome.as_dict(),
                           "plant_origin_ns": side.access.origin_ns,
                           "plant_ahead": side.access.plant_ahead})
        if log_path is not None:
            from rig.logs.reader import read_frames
            result.loop_delay = measure_loop_delays(read_frames(log_path)).as_dict()
        return result, outcome
