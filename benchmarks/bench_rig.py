"""Cost of a whole rig episode against the bare plant-stepping loop, side by side.

    .venv/bin/python benchmarks/bench_rig.py

A 10 s episode (1 ms plant step, 5 ms control period, LQR, 3 degree tilt) with every frame,
plant state and controller signal logged to MCAP, against stepping the same FMU for the same
10 s with nothing else (``Plant.step``: setFloat64, doStep, getFloat64, the FMI way; also shown:
the same loop on ``step_state``, which the rig's stepper calls, one foreign call a step), and the
episode without a log, to split bus+nodes from logging.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from _timing import best_of, table

from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeConfig, run_episode
from rig.control.design import lqr_gains
from rig.control.linear_model import LinearModel
from rig.plant_params import PlantParams
from rig.rig_config import ControllerConfig

DURATION_S = 10.0


def main() -> None:
    plant = Plant()
    gains = lqr_gains(LinearModel.upright())
    cfg = EpisodeConfig(controller=ControllerConfig(gains=tuple(gains.as_list())),
                        duration_s=DURATION_S)
    x0 = cfg.initial_state()
    steps = round(DURATION_S / (plant.step_ns * 1e-9))

    def bare() -> None:
        plant.start(PlantParams(track_limit=100.0), x0)
        for _ in range(steps):
            plant.step(0.0)

    def bare_fast() -> None:  # the rig's own step: one foreign call (dipStepState)
        plant.start(PlantParams(track_limit=100.0), x0)
        step_state = plant.step_state
        for _ in range(steps):
            step_state(0.0, plant.step_ns)

    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.mcap"
        result = run_episode(cfg, plant=plant, log_path=log)
        t_bare = best_of(bare)
        t_fast = best_of(bare_fast)
        t_logged = best_of(lambda: run_episode(cfg, plant=plant, log_path=log,
                                               measure_delay=False))
        t_nolog = best_of(lambda: run_episode(cfg, plant=plant))
        size = log.stat().st_size
    ms = 1e3
    print(f"10 s episode: {result.frames} frames, {steps} plant states, "
          f"{result.controller['commands']} commands; log {size / 1e6:.2f} MB; "
          f"held upright: {result.stabilized}")
    table([("bare plant loop (Plant.step x 10000)", t_bare * ms, "baseline"),
           ("bare loop, one call a step (step_state)", t_fast * ms,
            "what the rig's stepper calls"),
           ("rig episode, every frame logged to MCAP", t_logged * ms,
            f"real-time factor {DURATION_S / t_logged:.0f}x"),
           ("rig episode, no log", t_nolog * ms,
            f"real-time factor {DURATION_S / t_nolog:.0f}x")], baseline=t_bare * ms,
          unit="ms")
    print("goal: rig episode with logging <= 3.00x the bare loop")
    plant.close()


if __name__ == "__main__":
    main()
