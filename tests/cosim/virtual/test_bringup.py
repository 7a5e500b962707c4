"""The CANopen bring-up before a virtual-time episode: the canopen library's SDO client and
NMT master on the virtual bus, every frame logged, virtual time moving by what the bus models;
the loop after it is the loop of a run without bring-up, shifted to its start."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from rig_run import CONTROLLER

from cosim.devices.nodes import SimulatedDrive, SimulatedEncoder
from cosim.plant.fmu_plant import Plant
from cosim.sim_config import SimConfig
from cosim.virtual.bringup import VirtualBringup, bring_up_virtual
from cosim.virtual.episode import EpisodeConfig, EpisodeResult, run_episode
from cosim.virtual.master import VirtualTimeMaster
from rig.bus.faults import with_faults
from rig.bus.frames import TimedFrame
from rig.canopen.bringup import BringupError
from rig.cli.main import main
from rig.logs.reader import read_frames, read_metadata, read_topic
from rig.replay.check import check_controller
from rig.rig_config import RigConfig

CFG = EpisodeConfig(controller=CONTROLLER, duration_s=2.0)
START_NS = 100_000_000  # the loop's start: the devices' first heartbeat after the bring-up


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[EpisodeResult, Path]]:
    out = tmp_path_factory.mktemp("bringup")
    with Plant() as plant:
        return {name: (run_episode(CFG, plant=plant, log_path=out / f"{name}.mcap",
                                   bringup=bringup), out / f"{name}.mcap")
                for name, bringup in (("with", VirtualBringup()), ("without", None))}


def _from_first_sync(path: Path, shift_ns: int) -> list[tuple[int, int, int, bytes, str]]:
    frames = list(read_frames(path))
    first = next(i for i, tf in enumerate(frames) if tf.frame.can_id == 0x080)
    return [(tf.tx_ns - shift_ns, tf.rx_ns - shift_ns, tf.frame.can_id, tf.frame.data,
             tf.sender) for tf in frames[first:]]


def _frames_before_sync(path: Path, start_ns: int) -> list[tuple[int, int, int, bytes, str]]:
    frames = [tf for tf in read_frames(path) if tf.rx_ns >= start_ns]
    first = next(i for i, tf in enumerate(frames) if tf.frame.can_id == 0x080)
    return [(tf.tx_ns - start_ns, tf.rx_ns - start_ns, tf.frame.can_id, tf.frame.data,
             tf.sender) for tf in frames[:first]]


def _sdo(frames: list[TimedFrame], base: int) -> list[TimedFrame]:
    return [tf for tf in frames if base < tf.frame.can_id < base + 0x80]


def test_the_bring_up_is_logged_before_the_loop(runs: dict[str, tuple[EpisodeResult, Path]]
                                                ) -> None:
    result, log = runs["with"]
    frames = list(read_frames(log))
    before = [tf for tf in frames if tf.rx_ns < START_NS]
    assert all(tf.sender in ("bringup", "drive", "encoder_lower", "encoder_upper")
               for tf in before)
    # reset communication of each device, answered by its boot-up
    resets = [tf for tf in before if tf.frame.can_id == 0]
    assert [tf.frame.data for tf in resets] == [bytes([0x82, n]) for n in (1, 2, 3)]
    for n in (1, 2, 3):
        boot = [tf for tf in before if tf.frame.can_id == 0x700 + n and tf.frame.data == b"\0"]
        assert len(boot) == 2  # at power-on (t = 0) and after the reset
    # every SDO request answered, at once by the server, the next request sent when the
    # answer arrived: waiting for the answer ran the simulation, nothing else
    requests, answers = _sdo(frames, 0x600), _sdo(frames, 0x580)
    assert len(requests) == len(answers) > 50
    for request, answer in zip(requests, answers, strict=True):
        assert answer.frame.can_id == request.frame.can_id - 0x80
        assert answer.tx_ns == request.rx_ns and answer.rx_ns > answer.tx_ns
    for answer, following in zip(answers, requests[1:], strict=False):
        assert following.tx_ns == answer.rx_ns
    # the downloads (CiA 301 expedited, command 0x23/0x2B/0x2F) the summary says were made
    downloads = [struct.unpack_from("<HB", tf.frame.data, 1) for tf in requests
                 if tf.frame.data[0] in (0x23, 0x2B, 0x2F)]
    written = [(d["index"], d["subindex"]) for device in result.bringup["devices"]  # type: ignore[index]
               for d in device["written"]]
    assert downloads == written
    assert (0x6060, 0) in downloads and (0x1600, 1) in downloads
    assert requests[-1].rx_ns < START_NS <= min(tf.rx_ns for tf in frames
                                                 if tf.sender == "controller")
    assert read_metadata(log)["plant_start"] == {"origin_ns": str(START_NS),
                                                 "nodes_started_ns": "0"}
    assert result.bringup["loop_start_s"] == 0.1  # type: ignore[index]


def test_the_loop_after_it_is_the_loop_without_it_shifted(
        runs: dict[str, tuple[EpisodeResult, Path]]) -> None:
    (with_, log), (without, plain) = runs["with"], runs["without"]
    assert _from_first_sync(log, START_NS) == _from_first_sync(plain, 0)
    states = [(t - START_NS, m) for t, m in read_topic(log, "/plant/state")]
    assert states == list(read_topic(plain, "/plant/state"))
    for key in ("stabilized", "ise", "max_theta1_deg", "sim_time_s", "bus_load"):
        assert getattr(with_, key) == getattr(without, key), key
    bringup_frames = [tf for tf in read_frames(log) if tf.rx_ns < START_NS]
    assert with_.frames == without.frames + len(bringup_frames)
    # before the first SYNC: the controller's NMT start and boot-up, the devices' heartbeat,
    # which says Pre-operational (0x7F) where the devices of the other run had just booted
    start = [(f[0], f[1], f[2], f[4]) for f in _frames_before_sync(log, START_NS)]
    assert start == [(f[0], f[1], f[2], f[4]) for f in _frames_before_sync(plain, 0)]
    assert [f[3] for f in _frames_before_sync(log, START_NS)] == [
        b"\x01\x00", b"\x7f", b"\x7f", b"\x7f", b"\x00"]


def test_a_log_with_the_bring_up_replays(runs: dict[str, tuple[EpisodeResult, Path]],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    _, log = runs["with"]
    report = check_controller(log)
    assert report.ok, report.describe()
    assert main(["replay", "--plant", str(log)]) == 0
    assert "trajectory identical, bit for bit" in capsys.readouterr().out


def _devices(rig: RigConfig, master: VirtualTimeMaster) -> list[SimulatedDrive |
                                                                 SimulatedEncoder]:
    return [SimulatedDrive(rig, master), SimulatedEncoder(rig, master, upper=False),
            SimulatedEncoder(rig, master, upper=True)]


def test_a_missing_device_times_out_in_virtual_time() -> None:
    rig = RigConfig()
    with Plant() as plant:
        plant.start()
        master = VirtualTimeMaster(plant, rig, SimConfig())
        master.add_nodes(_devices(rig, master)[1:])  # no drive
        with pytest.raises(BringupError, match="node 1: no boot-up message within 2 s"):
            bring_up_virtual(master, rig, VirtualBringup())
        assert master.now == 2_000_000_000


def test_an_sdo_answer_lost_is_a_timeout_in_virtual_time() -> None:
    rig = RigConfig(faults=("drop:id=0x582,at=0",))
    with Plant() as plant:
        plant.start()
        master = VirtualTimeMaster(plant, rig, SimConfig())
        nodes, _ = with_faults(_devices(rig, master), rig, origin_ns=0)  # the bring-up's
        master.add_nodes(nodes)
        with pytest.raises(BringupError, match=r"node 2: reading 0x1000:00 .* no SDO response"):
            bring_up_virtual(master, rig, VirtualBringup(sdo_timeout_s=0.25))
        # the drive's checks took what their SDO transfers took (a few ms), then one wait of
        # 0.25 s for the answer (the client's abort after it expects none)
        assert 250_000_000 < master.now < 260_000_000


def test_simulate_brings_up_by_default(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    assert main(["simulate", "--duration", "0.5", "--out", str(tmp_path / "a.mcap")]) == 0
    out = capsys.readouterr().out
    assert "CANopen bring-up: 3 devices checked and configured over SDO" in out
    assert "the loop starts at t = 0.100 s of the log" in out
    assert main(["simulate", "--duration", "0.5", "--no-bringup",
                 "--out", str(tmp_path / "b.mcap")]) == 0
    assert "bring-up" not in capsys.readouterr().out
    assert not _sdo(list(read_frames(tmp_path / "b.mcap")), 0x600)
    assert _from_first_sync(tmp_path / "a.mcap", START_NS) == _from_first_sync(
        tmp_path / "b.mcap", 0)
