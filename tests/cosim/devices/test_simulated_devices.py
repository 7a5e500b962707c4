"""The simulated drive and encoders' options, each checked in a logged run against what a
real device with that option does, computed here independently of the node code."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from reference_loop import closed_loop
from rig_run import CONTROLLER, LQR

from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeConfig, run_episode
from rig.canopen.protocol import CobId, decode_encoder_tpdo1
from rig.logs.reader import read_frames, read_topic
from rig.rig_config import RigConfig

PERIOD_S = 0.005
SYNC_WIRE_S = 55 / 500_000  # a 0-byte standard frame, worst-case stuffing, at 500 kbit/s
COUNTS_PER_RAD = 16384 / (2 * math.pi)
STATE = ("x", "theta1", "theta2", "dx", "dtheta1", "dtheta2")


@pytest.fixture(scope="module")
def plant(fmu_paths: dict[int, Path]) -> Plant:
    with Plant(fmu_paths[2]) as p:
        yield p


def _states(log: Path) -> np.ndarray:
    return np.array([[m[k] for k in STATE] for _, m in read_topic(log, "/plant/state")])


def test_apply_at_sync_latches_each_command_until_the_next_sync(plant: Plant, tmp_path: Path
                                                                ) -> None:
    # CST style: the torque computed from the sample at SYNC n reaches the plant at SYNC n+1,
    # so the loop delay is exactly one control period, whatever the bus adds
    log = tmp_path / "latched.mcap"
    cfg = EpisodeConfig(controller=CONTROLLER, duration_s=1.0, rig=RigConfig(apply_at_sync=True))
    run_episode(cfg, plant=plant, log_path=log)
    _, expected = closed_loop(np.array([0.0, np.radians(3), np.radians(3), 0, 0, 0]),
                              LQR.K.ravel(), cfg.params, period_s=PERIOD_S,
                              sample_offset_s=SYNC_WIRE_S, loop_delay_s=PERIOD_S,
                              duration_s=1.0)
    states = _states(log)
    assert np.max(np.abs(states - expected[1:])) < 1e-6
    # and not what the unlatched drive does (the delay would be the bus's ~1.2 ms)
    _, unlatched = closed_loop(np.array([0.0, np.radians(3), np.radians(3), 0, 0, 0]),
                               LQR.K.ravel(), cfg.params, period_s=PERIOD_S,
                               sample_offset_s=SYNC_WIRE_S, loop_delay_s=0.00119,
                               duration_s=1.0)
    assert np.max(np.abs(states - unlatched[1:])) > 1e-5


@pytest.mark.parametrize("mode", ["relative", "absolute"])
def test_the_upper_encoder_reports_the_configured_angle(plant: Plant, tmp_path: Path, mode: str
                                                        ) -> None:
    log = tmp_path / f"{mode}.mcap"
    cfg = EpisodeConfig(controller=CONTROLLER, duration_s=0.5,
                        rig=RigConfig(upper_encoder=mode))  # type: ignore[arg-type]
    result = run_episode(cfg, plant=plant, log_path=log)
    assert result.stabilized or not result.fell  # the controller reads either mode right
    grid = _states(log)  # on the 1 ms plant grid, from t = 1 ms
    counts = [(tf.rx_ns, decode_encoder_tpdo1(tf.frame.data)[0]) for tf in read_frames(log)
              if tf.frame.can_id == CobId.ENC_UPPER_TPDO1]
    assert len(counts) >= 90
    for rx_ns, value in counts:
        # the sample was taken when SYNC reached the encoder, a fraction of a ms before rx:
        # the grid point just before it is within a few counts at these speeds
        i = min(max(int((rx_ns * 1e-9 - SYNC_WIRE_S) * 1000) - 1, 0), len(grid) - 1)
        theta1, theta2 = grid[i, 1], grid[i, 2]
        angle = theta2 - theta1 if mode == "relative" else theta2
        assert abs(value - angle * COUNTS_PER_RAD) < 4


def test_a_per_id_latency_override_delays_that_id_only(plant: Plant, tmp_path: Path) -> None:
    log = tmp_path / "override.mcap"
    upper = int(CobId.ENC_UPPER_TPDO1)
    cfg = EpisodeConfig(controller=CONTROLLER, duration_s=0.5,
                        rig=RigConfig(latency_by_id=((upper, 2_000_000),)))
    run_episode(cfg, plant=plant, log_path=log)
    latency: dict[int, list[float]] = {}
    for tf in read_frames(log):
        latency.setdefault(tf.frame.can_id, []).append((tf.rx_ns - tf.tx_ns) * 1e-9)
    # it wins the bus after 0x181 (6 bytes) and 0x182 (8 bytes), takes its own 8 bytes'
    # wire time, then the 2 ms added on top
    assert max(abs(v - (0.002 + (115 + 135 + 135) / 500_000)) for v in latency[upper]) < 1e-9
    lower = latency[int(CobId.ENC_LOWER_TPDO1)]
    assert max(lower) < 0.001  # no added latency: only wire time and arbitration
    assert max(abs(v - SYNC_WIRE_S) for v in latency[int(CobId.SYNC)]) < 1e-9
