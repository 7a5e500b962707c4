"""Replay of a real rig run's log: onto python-can's virtual bus (virtual and wall clock), the
closed-loop controller check, and the plant re-simulation."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import can
import pytest

from cosim.plant.fmu_plant import Plant
from cosim.plant.resim import resimulate_plant
from rig.bus.frames import Frame, TimedFrame
from rig.canopen.protocol import CobId, decode_rpdo1
from rig.cli.main import main
from rig.errors import ConfigError
from rig.logs.can_plugin import s_to_ns
from rig.logs.reader import read_frames, read_metadata, read_topic
from rig.logs.writer import RunLogWriter
from rig.replay.check import check_controller, scaled_gains
from rig.replay.player import ReplayOptions, VirtualClock, WallClock, replay

RPDO1, SYNC = int(CobId.DRIVE_RPDO1), int(CobId.SYNC)


@pytest.fixture(scope="module")
def frames(rig_log: Path) -> list[TimedFrame]:
    return list(read_frames(rig_log))


@pytest.fixture
def virtual_pair(request: pytest.FixtureRequest) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """A sender and a receiver on one fresh virtual channel that keeps timestamps."""
    channel = f"replay-{request.node.name}"
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel=channel)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0)) is not None:
        out.append(msg)
    return out


def copy_log(src: Path, dst: Path, change: Callable[[list[TimedFrame]], list[TimedFrame]]
             ) -> None:
    """``src``'s configuration and its frames as ``change`` leaves them (a tampered log)."""
    meta = read_metadata(src)
    with RunLogWriter(dst) as log:
        log.metadata("config", meta["config"])
        for tf in change(list(read_frames(src))):
            log.timed_frame(tf)


# -- onto a bus ----------------------------------------------------------------------------

def test_virtual_time_replay_delivers_every_frame_in_order_at_its_time(
        rig_log: Path, frames: list[TimedFrame], virtual_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    tx, rx = virtual_pair
    report = replay(rig_log, tx, clock=VirtualClock())
    got = drain(rx)
    assert report.frames == len(got) == len(frames) == 2475
    assert [Frame.from_message(m) for m in got] == [tf.frame for tf in frames]
    assert [s_to_ns(m.timestamp) for m in got] == [tf.rx_ns for tf in frames]  # to the ns
    assert report.error is not None and report.error.max_s == 0.0
    assert report.duration_s == pytest.approx((frames[-1].rx_ns - frames[0].rx_ns) * 1e-9)


def test_the_log_is_read_before_the_replay_clock_starts(
        rig_log: Path, frames: list[TimedFrame], virtual_pair: tuple[can.BusABC, can.BusABC],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Reading and decoding a frame costs tens of us: a log of up to READ_AHEAD frames is
    read whole before the clock starts, so that its timing is not paid inside the timed loop."""
    from rig.replay import player

    read = []

    def counted(path: Path) -> Iterator[TimedFrame]:
        for tf in read_frames(path):
            read.append(tf)
            yield tf

    class Watching(VirtualClock):
        def __init__(self) -> None:
            super().__init__()
            self.read_at_start: int | None = None

        def now_ns(self) -> int:
            if self.read_at_start is None:
                self.read_at_start = len(read)
            return super().now_ns()

    monkeypatch.setattr(player, "read_frames", counted)
    clock = Watching()
    tx, _ = virtual_pair
    assert replay(rig_log, tx, clock=clock).frames == len(frames)
    assert clock.read_at_start == len(frames) < player.READ_AHEAD
    monkeypatch.setattr(player, "READ_AHEAD", 100)  # a longer log: the rest as it goes
    read.clear()
    clock = Watching()
    assert replay(rig_log, tx, clock=clock).frames == len(frames)
    assert clock.read_at_start == 100 and len(read) == len(frames)


def test_window_filter_remap_loop_and_rate(
        rig_log: Path, frames: list[TimedFrame], virtual_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    tx, rx = virtual_pair
    opts = ReplayOptions(rate=2.0, start_s=0.5, end_s=1.0, loop=3, ids=frozenset({RPDO1, SYNC}),
                         remap={RPDO1: 0x301})
    report = replay(rig_log, tx, opts, clock=VirtualClock())
    t0 = frames[0].rx_ns
    window = [tf for tf in frames if t0 + 500_000_000 <= tf.rx_ns < t0 + 1_000_000_000]
    kept = [tf for tf in window if tf.frame.can_id in (RPDO1, SYNC)]
    first = window[0].rx_ns
    expected = [(0x301 if tf.frame.can_id == RPDO1 else SYNC, tf.frame.data,
                 first + round((tf.rx_ns - first + k * 500_000_000) / 2))
                for k in range(3) for tf in kept]
    got = drain(rx)
    assert [(m.arbitration_id, bytes(m.data), s_to_ns(m.timestamp)) for m in got] == expected
    assert (report.frames, report.loops, report.skipped) == (len(expected), 3,
                                                             len(window) - len(kept))


def test_wall_clock_replay_keeps_the_timing(rig_log: Path, frames: list[TimedFrame]) -> None:
    # A sender that stamps each frame when it really goes out.
    tx, rx = (can.Bus(interface="virtual", channel="replay-wall") for _ in range(2))
    try:
        report = replay(rig_log, tx, ReplayOptions(end_s=0.5), clock=WallClock())
        got = drain(rx)
    finally:
        tx.shutdown()
        rx.shutdown()
    window = [tf for tf in frames if tf.rx_ns < frames[0].rx_ns + 500_000_000]
    assert [Frame.from_message(m) for m in got] == [tf.frame for tf in window]
    # Where the receiver saw each frame, against the log (both from the first frame, s).
    seen = [(m.timestamp - got[0].timestamp) - (tf.rx_ns - window[0].rx_ns) * 1e-9
            for m, tf in zip(got, window, strict=True)]
    e = report.error
    assert e is not None and e.count == len(window)
    print(f"\nwall-clock replay of {len(window)} frames: send-time error p50 "
          f"{e.median_s * 1e6:.1f} us, p99 {e.p99_s * 1e6:.1f} us, max {e.max_s * 1e6:.1f} us; "
          f"receiver-side max |error| {max(map(abs, seen)) * 1e6:.1f} us")
    # Loose bounds: a shared CI machine may preempt the process for milliseconds.
    assert e.median_s < 200e-6
    assert e.max_s < 0.1
    assert report.duration_s == pytest.approx(0.5, abs=0.1)


def test_rate_zero_sends_as_fast_as_possible(
        rig_log: Path, virtual_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = virtual_pair
    report = replay(rig_log, tx, ReplayOptions(rate=0), clock=WallClock())
    assert report.frames == len(drain(rx)) == 2475
    assert report.error is None and report.duration_s < 1.0  # the log spans 2 s


@pytest.mark.parametrize("kwargs", [
    {"rate": -1.0}, {"rate": float("nan")}, {"start_s": -0.1}, {"start_s": 1.0, "end_s": 0.5},
    {"loop": 0}, {"remap": {0x201: 1 << 29}},
])
def test_bad_replay_options_are_config_errors(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        ReplayOptions(**kwargs)


def test_remapping_a_standard_frame_past_11_bits_is_refused(
        rig_log: Path, virtual_pair: tuple[can.BusABC, can.BusABC]) -> None:
    with pytest.raises(ConfigError, match="11-bit"):
        replay(rig_log, virtual_pair[0], ReplayOptions(remap={RPDO1: 0x801}),
               clock=VirtualClock())


def test_replay_cli_on_the_virtual_interface(rig_log: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(rig_log), "--interface", "virtual", "--virtual-time",
                 "--filter", "0x201", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == 399 and out["skipped"] == 2475 - 399
    assert out["error"]["max_s"] == 0.0


# -- closed-loop re-simulation of the controller ----------------------------------------

def test_check_reproduces_every_recorded_command(rig_log: Path,
                                                 frames: list[TimedFrame]) -> None:
    report = check_controller(rig_log)
    assert report.ok, report.describe()
    sent = [tf for tf in frames if tf.sender == "controller"]
    assert report.recorded == len(sent) == 819
    assert report.by_id[RPDO1] == 399 and report.by_id[SYNC] == 399
    assert report.fed == sum(tf.frame.can_id in (0x181, 0x182, 0x183, 0x281) for tf in frames)
    # The SYNC and heartbeat queued at t = 2 s were still on the bus when the run ended.
    assert report.in_flight == report.produced - report.recorded == 2


def test_check_names_the_first_frame_that_changed_gains_alter(rig_log: Path) -> None:
    report = check_controller(rig_log, lambda c: scaled_gains(c, 1.01))
    assert not report.ok
    d = report.first_difference
    assert d is not None and d.expected is not None and d.got is not None
    # Predicted independently: the logged force (before saturation to the drive's per mille)
    # times 1.01, rounded to the torque the RPDO1 carries (20 per mille per N by default).
    commands = [(t, msg) for t, msg in read_topic(rig_log, "/controller/command")]
    first_t = next(t for t, msg in commands
                   if msg["enabled"] and round(msg["force_n"] * 1.01 * 20) != round(
                       msg["force_n"] * 20))
    assert d.t_ns == d.expected.tx_ns == d.got.tx_ns == first_t
    assert d.expected.frame.can_id == d.got.frame.can_id == RPDO1
    (_, recorded), (_, resimulated) = decode_rpdo1(d.expected.frame.data), decode_rpdo1(
        d.got.frame.data)
    assert recorded != resimulated
    assert "0x201 DRIVE_RPDO1" in d.describe() and f"t={first_t / 1e9:.9f} s" in d.describe()


def test_check_reports_a_tampered_and_a_missing_frame(rig_log: Path, tmp_path: Path) -> None:
    def tamper(frames: list[TimedFrame]) -> list[TimedFrame]:
        i = [k for k, tf in enumerate(frames) if tf.frame.can_id == RPDO1][100]
        data = bytearray(frames[i].frame.data)
        data[2] ^= 1
        frames[i] = frames[i]._replace(frame=frames[i].frame._replace(data=bytes(data)))
        return frames

    copy_log(rig_log, tmp_path / "tampered.mcap", tamper)
    d = check_controller(tmp_path / "tampered.mcap").first_difference
    rpdos = [tf for tf in read_frames(rig_log) if tf.frame.can_id == RPDO1]
    assert d is not None and d.got is not None and d.expected is not None
    assert d.got.frame == rpdos[100].frame and d.expected.frame != rpdos[100].frame
    assert d.t_ns == rpdos[100].tx_ns

    syncs = [tf for tf in read_frames(rig_log) if tf.frame.can_id == SYNC]
    copy_log(rig_log, tmp_path / "missing.mcap",
             lambda frames: [tf for tf in frames if tf != syncs[50]])
    d = check_controller(tmp_path / "missing.mcap").first_difference
    assert d is not None and d.got is not None
    assert d.t_ns == syncs[50].tx_ns and d.got.frame.can_id == SYNC


def test_check_cli_passes_then_fails_when_the_gains_change(
        rig_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", "--check", str(rig_log)]) == 0
    assert capsys.readouterr().out.startswith("OK controller")
    assert main(["replay", "--check", "--scale-gains", "1.01", str(rig_log)]) == 1
    out = capsys.readouterr().out
    assert out.startswith("DIFFERENT") and "first difference: frame #" in out
    assert "0x201 DRIVE_RPDO1" in out
    gains = json.loads(read_metadata(rig_log)["config"]["controller"])["gains"]
    assert main(["replay", "--check", "--gains", ",".join(map(repr, gains)), str(rig_log)]) == 0
    capsys.readouterr()
    gains[1] *= 1.001
    assert main(["replay", "--check", "--gains", ",".join(map(repr, gains)), str(rig_log),
                 "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert not out["ok"] and "0x201" in out["first_difference"]


# -- plant re-simulation ------------------------------------------------------------------

@pytest.mark.parametrize("fmi", [2, 3])
def test_plant_resimulation_reproduces_the_trajectory_exactly(
        rig_log: Path, fmu_paths: dict[int, Path], fmi: int) -> None:
    # Same C model in both FMI versions, stepped at the same instants: not one bit differs.
    with Plant(fmu_paths[fmi]) as plant:
        report = resimulate_plant(rig_log, plant=plant)
    assert report.states == 2000
    assert report.max_state_deviation == 0.0 and report.max_force_deviation_n == 0.0


def test_plant_resimulation_sees_a_one_percent_heavier_link(
        rig_log: Path, fmu_paths: dict[int, Path]) -> None:
    from rig.logs.run_config import read_logged_config

    params, _ = read_logged_config(rig_log).require_plant()
    with Plant(fmu_paths[2]) as plant:
        report = resimulate_plant(rig_log, plant=plant, params=replace(params, m2=params.m2 * 1.01))
    assert report.max_force_deviation_n == 0.0  # the recorded commands, whatever the plant
    assert report.max_deviation["theta2"] > 1e-3


def test_plant_cli(rig_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", "--plant", str(rig_log), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["max_deviation"]["theta1"] == 0.0
    assert main(["replay", "--plant", str(rig_log), "--param", "m2=0.76"]) == 1
    assert capsys.readouterr().out.startswith("DIFFERENT plant")
