"""The virtual-time rig end to end: control through CAN frames, real delay, exact timing, MCAP."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from reference_loop import closed_loop
from rig_run import CONTROLLER, LQR

from cosim.devices.nodes import SimulatedDrive, SimulatedEncoder
from cosim.plant.fmu_plant import Plant
from cosim.sim_config import SimConfig
from cosim.virtual.episode import EpisodeConfig, EpisodeResult, run_episode
from cosim.virtual.master import VirtualTimeMaster
from rig.bus.wire_timing import frame_bits, transmission_ns
from rig.canopen.protocol import CobId, EmcyCode, decode_emcy
from rig.control.controller import ControllerNode
from rig.control.delay_margin import delay_margin
from rig.control.linear_model import LinearModel
from rig.logs.reader import read_frames, read_topic
from rig.logs.writer import RunLogWriter
from rig.rig_config import RigConfig

MODEL = LinearModel.upright()
PERIOD_S = 0.005
BITRATE = 500_000


# Worst-case bits on the wire of a classic CAN data frame with an 11-bit ID, 3-bit
# interframe space included, by data length: the closed form of Davis, Burns, Bril and Lukkien
# (2007), 8n + 47 + floor((34 + 8n - 1) / 4), written out here as numbers, independently of
# rig.bus.wire_timing; 29-bit IDs: 8n + 67 + floor((54 + 8n - 1) / 4).
WORST_CASE_BITS = {0: 55, 1: 65, 2: 75, 3: 85, 4: 95, 5: 105, 6: 115, 7: 125, 8: 135}
WORST_CASE_BITS_EXTENDED = {0: 80, 4: 120, 8: 160}


def wire_s(dlc: int) -> float:
    return WORST_CASE_BITS[dlc] / BITRATE


# No added latency: SYNC (0 bytes) reaches the sensors, the four TPDOs (6, 8, 8, 6 bytes) go
# out one after another by arbitration, then the 4-byte RPDO1.
SAMPLE_OFFSET_S = wire_s(0)
BASE_LOOP_S = wire_s(6) + wire_s(8) + wire_s(8) + wire_s(6) + wire_s(4)


@pytest.fixture(scope="module")
def rig_plant(fmu_paths) -> Iterator[Plant]:
    with Plant(fmu_paths[2]) as p:
        yield p


@pytest.fixture(scope="module")
def lqr_run(rig_plant: Plant, tmp_path_factory: pytest.TempPathFactory
            ) -> tuple[EpisodeResult, Path]:
    log = tmp_path_factory.mktemp("rig") / "lqr.mcap"
    return run_episode(EpisodeConfig(controller=CONTROLLER), plant=rig_plant, log_path=log), log


def test_worst_case_frame_lengths_are_the_textbook_values() -> None:
    assert {n: frame_bits(n) for n in range(9)} == WORST_CASE_BITS
    assert {n: frame_bits(n, extended=True) for n in (0, 4, 8)} == WORST_CASE_BITS_EXTENDED
    assert transmission_ns(8, 1_000_000) == 135_000
    assert transmission_ns(1, 500_000) == 130_000


def test_lqr_holds_three_degrees_upright_over_ten_seconds(lqr_run) -> None:
    result, _ = lqr_run
    assert result.stabilized and not result.fell
    assert result.sim_time_s == pytest.approx(10.0)
    assert result.max_cart_m < 0.3
    assert result.controller["commands"] >= 1990


def test_trajectory_agrees_with_the_independent_loop_reference(lqr_run) -> None:
    result, log = lqr_run
    states = np.array([[m[k] for k in ("x", "theta1", "theta2", "dx", "dtheta1", "dtheta2")]
                       for _, m in read_topic(log, "/plant/state")])
    _, expected = closed_loop(
        np.array([0.0, np.radians(3), np.radians(3), 0, 0, 0]), LQR.K.ravel(),
        MODEL.params, period_s=PERIOD_S, sample_offset_s=SAMPLE_OFFSET_S,
        loop_delay_s=BASE_LOOP_S, duration_s=10.0)
    assert states.shape == expected[1:].shape
    assert result.loop_delay["loop"]["median_s"] == pytest.approx(BASE_LOOP_S, abs=1e-9)
    # The same sampled, quantized loop. Between two count flips the quantized feedback does
    # not react to tiny differences, so integration round-off (1e-12) grows at the plant's
    # unstable 10.4 rad/s until it flips one rounding decision. Until then (first second) the
    # two agree to a micro-radian; after it, to a few encoder counts (1 count = 0.38 mrad).
    first_second = slice(0, 1000)
    assert np.max(np.abs(states[first_second] - expected[1:][first_second])) < 1e-6
    count = 2 * np.pi / 16384
    assert np.max(np.abs(states[:, 1:3] - expected[1:, 1:3])) < 5 * count
    assert np.max(np.abs(states[:, 0] - expected[1:, 0])) < 5e-3


@pytest.mark.parametrize("side", ["under", "over"])
def test_the_delay_is_real_at_the_predicted_margin(rig_plant: Plant, side: str) -> None:
    margin = delay_margin(MODEL, LQR.K, PERIOD_S)  # total loop delay the analysis allows
    assert margin == pytest.approx(0.0310, abs=2e-4)  # 31.0 ms, the analysis's figure
    total = margin - 0.002 if side == "under" else margin + 0.002
    cfg = EpisodeConfig(controller=CONTROLLER,
                        rig=RigConfig().with_delay(command_s=total - BASE_LOOP_S))
    result = run_episode(cfg, plant=rig_plant)
    if side == "under":
        assert result.stabilized, result.as_dict()
    else:
        assert result.fell, result.as_dict()


def test_measured_latency_is_latency_plus_wire_time(rig_plant: Plant, tmp_path: Path) -> None:
    command, feedback = 0.007, 0.003
    cfg = EpisodeConfig(controller=CONTROLLER, duration_s=1.0,
                        rig=RigConfig().with_delay(command_s=command, feedback_s=feedback))
    log = tmp_path / "timing.mcap"
    run_episode(cfg, plant=rig_plant, log_path=log)
    frames = list(read_frames(log))
    by_id: dict[int, list[int]] = {}
    for tf in frames:
        by_id.setdefault(tf.frame.can_id, []).append(tf.rx_ns - tf.tx_ns)
    rpdo = by_id[CobId.DRIVE_RPDO1]
    assert len(rpdo) > 150
    assert max(abs(v * 1e-9 - (command + wire_s(4))) for v in rpdo) < 1e-6
    assert max(abs(v * 1e-9 - wire_s(0)) for v in by_id[CobId.SYNC]) < 1e-6
    # TPDOs all queue at the same SYNC: the first by arbitration waits for nothing, the rest
    # wait exactly for the frames ahead of them (lower IDs win)
    assert all(abs(v * 1e-9 - (feedback + wire_s(6))) < 1e-6 for v in by_id[CobId.DRIVE_TPDO1])
    ahead = wire_s(6) + wire_s(8) + wire_s(8)
    assert all(abs(v * 1e-9 - (feedback + ahead + wire_s(6))) < 1e-6
               for v in by_id[CobId.DRIVE_TPDO2])


def _payloads(log: Path) -> list[tuple[str, int, int, bytes]]:
    with log.open("rb") as f:
        return [(ch.topic, m.log_time, m.publish_time, m.data)
                for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def test_same_inputs_and_seed_give_identical_payloads(rig_plant: Plant, tmp_path: Path) -> None:
    rig = RigConfig(seed=7, latency_jitter_ns=200_000).with_delay(command_s=0.004)
    cfg = EpisodeConfig(controller=CONTROLLER, rig=rig, sim=SimConfig(encoder_noise_counts=2.0),
                        duration_s=2.0)
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    run_episode(cfg, plant=rig_plant, log_path=a)
    run_episode(cfg, plant=rig_plant, log_path=b)
    other = replace(cfg, rig=replace(rig, seed=8))
    run_episode(other, plant=rig_plant, log_path=c)
    assert _payloads(a) == _payloads(b)
    assert _payloads(a) != _payloads(c)  # the seed really drives noise and jitter


def test_log_opens_with_mcap_and_every_frame_validates(lqr_run) -> None:
    _, log = lqr_run
    checked = 0
    with log.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        validators = {}
        for schema, channel, message in reader.iter_messages(topics=["/can/frames"]):
            if channel.id not in validators:
                assert schema.encoding == "jsonschema"
                validators[channel.id] = jsonschema.Draft202012Validator(
                    json.loads(schema.data))
            validators[channel.id].validate(json.loads(message.data))
            checked += 1
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert checked == summary.statistics.channel_message_counts[1] > 10_000
    assert {"config", "provenance", "summary"} <= set(metadata)
    assert len(metadata["provenance"]["fmu_sha256"]) == 64
    assert json.loads(metadata["config"]["controller"])["gains"] == pytest.approx(LQR.as_list())


class _ControllerThatDies(ControllerNode):
    """Stops sending anything (SYNC, commands, heartbeats) after ``die_ns``."""

    die_ns = 1_000_000_000

    def on_timer(self, tag: str, now_ns: int) -> None:
        if now_ns < self.die_ns:
            super().on_timer(tag, now_ns)


def test_drive_quick_stops_when_the_controller_heartbeat_stops(rig_plant: Plant,
                                                               tmp_path: Path) -> None:
    log = tmp_path / "dead.mcap"
    cfg = EpisodeConfig(controller=CONTROLLER, duration_s=2.0)
    rig = cfg.rig
    with RunLogWriter(log) as writer:
        rig_plant.start(cfg.params, cfg.initial_state())
        master = VirtualTimeMaster(rig_plant, rig, cfg.sim, log=writer)
        drive = SimulatedDrive(rig, master)
        master.add_nodes([drive, SimulatedEncoder(rig, master, upper=False),
                          SimulatedEncoder(rig, master, upper=True),
                          _ControllerThatDies(rig, CONTROLLER)])
        master.run(2_000_000_000)
    emcy = [tf for tf in read_frames(log) if tf.frame.can_id == CobId.DRIVE_EMCY]
    # RPDOs stop with the controller: the RPDO watchdog (3 periods) acts first, long before
    # the heartbeat consumer (0.25 s), which still reports its loss (torque already off)
    assert len(emcy) == 1 and decode_emcy(emcy[0].frame.data)[0] == EmcyCode.RPDO_TIMEOUT
    period = rig.control_period_ns * 1e-9
    assert emcy[0].tx_ns * 1e-9 - 1.0 <= (rig.rpdo_timeout_periods + 1) * period + 1e-9
    assert drive.summary()["heartbeat_lost"] and not drive.power.torque_enabled
    forces = [m["force_n"] for t, m in read_topic(log, "/plant/state") if t > emcy[0].tx_ns]
    assert forces and all(f == 0.0 for f in forces)


def test_the_state_sampled_at_an_instant_follows_a_restart_at_that_instant(
        rig_plant: Plant) -> None:
    # The master keeps the state of the current instant for the devices that sample it at one
    # SYNC; a re-simulation's restart at that instant must not leave them the old one.
    cfg = EpisodeConfig(controller=CONTROLLER, duration_s=1.0)
    rig_plant.start(cfg.params, cfg.initial_state())
    master = VirtualTimeMaster(rig_plant, cfg.rig, cfg.sim)
    master.run(3_000_000)
    before = master.plant_state()
    assert before == rig_plant.state() and before != tuple(cfg.initial_state())
    restart = (0.01, 0.02, -0.03, 0.0, 0.1, -0.1)
    master.restart_plant(cfg.params, restart)
    assert master.plant_state() == restart
