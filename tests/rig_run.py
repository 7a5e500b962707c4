"""Shared by the tests that run the rig: the LQR controller, a real rig run's MCAP log for the
tests that read logs back (replay, export, info), and the real-time vs virtual-time comparison."""

from __future__ import annotations

import math
from pathlib import Path

from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeConfig, EpisodeResult, run_episode
from rig.control.design import lqr_gains
from rig.control.linear_model import LinearModel
from rig.logs.reader import read_metadata, read_topic

LQR = lqr_gains(LinearModel.upright())
CONTROLLER = LQR.controller()
DURATION_S = 2.0
# max |theta1(real) - theta1(virtual)| over a run, compared on the plant's 1 ms grid.
# Measured in UML (one CPU shared by both sides, ~1.3 ms p99 SYNC jitter): 0.05 deg, of a
# 4.1 deg peak; in one process on a shared 2-vCPU host 0.02-0.06 deg. The bound leaves room
# for a busier machine.
THETA1_AGREEMENT_DEG = 0.25


def make_rig_log(path: Path, plant: Plant) -> EpisodeResult:
    """An LQR episode from 3 degrees, logged to ``path``."""
    cfg = EpisodeConfig(controller=CONTROLLER, duration_s=DURATION_S)
    return run_episode(cfg, plant=plant, log_path=path)


def real_vs_virtual_theta1(real_log: Path, cfg: EpisodeConfig, virtual_log: Path
                           ) -> tuple[EpisodeResult, int, float]:
    """Run ``cfg`` in virtual time (logged to ``virtual_log``) and compare theta1 with the
    real-time run logged at ``real_log``: the virtual result, how many plant states both
    logs hold at the same plant time, and the largest |difference| there, degrees."""
    origin = int(read_metadata(real_log)["plant_start"]["origin_ns"])
    real = {t - origin: m["theta1"] for t, m in read_topic(real_log, "/plant/state")}
    result = run_episode(cfg, log_path=virtual_log)
    virtual = {t: m["theta1"] for t, m in read_topic(virtual_log, "/plant/state")}
    common = set(real) & set(virtual)
    worst = max((abs(real[t] - virtual[t]) for t in common), default=math.inf)
    return result, len(common), math.degrees(worst)
