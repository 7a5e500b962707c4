"""Cost of a whole rig episode against the bare plant-stepping loop, side by side.

    .venv/bin/python benchmarks/bench_rig.py [--episodes-only]

A 10 s episode (1 ms plant step, 5 ms control period, LQR, 3 degree tilt) with every frame,
plant state and controller signal logged to MCAP, against stepping the same FMU for the same
10 s with nothing else (``Plant.step``: setFloat64, doStep, getFloat64, the FMI way; also shown:
the same loop on ``step_state``, one call of the rig's own a step: dipStepState, through the
compiled build's extension where it is there, else ctypes; the stepper itself takes the grid
steps between two events in one dipStepGrid call), and the
episode without a log, to split bus+nodes from logging. With the compiled hot path
(rig.compiled) in use, the two episode rows and the bare loop (the Plant is compiled too)
are also measured in plain Python (a child process with DIP_RIG_PURE_PYTHON=1, same machine,
same script run). Each row is the best of
seven rounds that run every row once, so a load that drifts slows them alike.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _timing import best_of_rounds, table

from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeConfig, run_episode
from rig import compiled
from rig.control.design import lqr_gains
from rig.control.linear_model import LinearModel
from rig.plant_params import PlantParams
from rig.rig_config import ControllerConfig

DURATION_S = 10.0


def episode_config() -> EpisodeConfig:
    """The benchmarked episode: LQR, the default rig, DURATION_S from the 3 degree tilt."""
    gains = lqr_gains(LinearModel.upright())
    return EpisodeConfig(controller=ControllerConfig(gains=tuple(gains.as_list())),
                         duration_s=DURATION_S)


def bare_plant_loop(plant: Plant, x0: tuple[float, ...], steps: int) -> None:
    """The baseline: ``steps`` plain FMI steps of ``plant`` from ``x0``, no force, no stop."""
    plant.start(PlantParams(track_limit=100.0), x0)
    for _ in range(steps):
        plant.step(0.0)


def main() -> None:
    plant = Plant()
    cfg = episode_config()
    x0 = cfg.initial_state()
    steps = round(DURATION_S / (plant.step_ns * 1e-9))

    def bare() -> None:
        bare_plant_loop(plant, x0, steps)

    def bare_fast() -> None:  # the rig's own step: one foreign call (dipStepState)
        plant.start(PlantParams(track_limit=100.0), x0)
        step_state = plant.step_state
        for _ in range(steps):
            step_state(0.0, plant.step_ns)

    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.mcap"
        result = run_episode(cfg, plant=plant, log_path=log)
        episodes = {"logged": lambda: run_episode(cfg, plant=plant, log_path=log,
                                                  measure_delay=False),
                    "no log": lambda: run_episode(cfg, plant=plant)}
        if "--episodes-only" in sys.argv:  # the plain-Python child of the run below
            t = best_of_rounds({**episodes, "bare": bare})
            print(json.dumps([t["logged"], t["no log"], t["bare"]]))
            return
        t = best_of_rounds({**episodes, "bare": bare, "fast": bare_fast})
        t_logged, t_nolog, t_bare, t_fast = t["logged"], t["no log"], t["bare"], t["fast"]
        size = log.stat().st_size
    pure = _plain_python_episodes() if compiled.active() else None
    ms = 1e3
    print(f"10 s episode: {result.frames} frames, {steps} plant states, "
          f"{result.controller['commands']} commands; log {size / 1e6:.2f} MB; "
          f"held upright: {result.stabilized}")
    rows = [("bare plant loop (Plant.step x 10000)", t_bare * ms, "baseline"),
            ("bare loop, one call a step (step_state)", t_fast * ms,
             "the rig's own call (dipStepState)"),
            ("rig episode, every frame logged to MCAP", t_logged * ms,
             f"real-time factor {DURATION_S / t_logged:.0f}x"),
            ("rig episode, no log", t_nolog * ms,
             f"real-time factor {DURATION_S / t_nolog:.0f}x")]
    if pure is not None:
        rows += [("  the same, logged, plain Python", pure[0] * ms,
                  f"compiled: {pure[0] / t_logged:.2f}x faster"),
                 ("  the same, no log, plain Python", pure[1] * ms,
                  f"compiled: {pure[1] / t_nolog:.2f}x faster"),
                 ("  bare plant loop, plain Python", pure[2] * ms,
                  f"the compiled logged episode is {t_logged / pure[2]:.2f}x this loop")]
    table(rows, baseline=t_bare * ms, unit="ms")
    print(f"compiled hot path: {compiled.active() or 'none (plain Python)'}")
    print("goal: rig episode with logging <= 3.00x the bare loop")
    plant.close()


def _plain_python_episodes() -> tuple[float, float, float]:
    """The logged and unlogged episode times and the bare loop's (s) of this script in
    plain Python (where Plant.step, compiled in the build, runs interpreted)."""
    env = {**os.environ, compiled.PURE_ENV: "1"}
    out = subprocess.run([sys.executable, __file__, "--episodes-only"], env=env, check=True,
                         capture_output=True, text=True).stdout
    logged, nolog, bare = json.loads(out.splitlines()[-1])
    return float(logged), float(nolog), float(bare)


if __name__ == "__main__":
    main()
