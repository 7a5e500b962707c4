"""Replay onto a real SocketCAN vcan: every frame arrives, in order, on time."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from rig.bus.frames import Frame, TimedFrame
from rig.bus.vcan import vcan_up
from rig.logs.writer import RunLogWriter
from rig.replay.player import ReplayOptions, replay

pytestmark = [pytest.mark.vcan, pytest.mark.realtime]

N_CYCLES = 100  # 0.5 s of the rig's 5 ms cycle: SYNC, four TPDOs, RPDO1
CYCLE = ((0x080, b"", 0), (0x181, bytes(6), 230_000), (0x182, bytes(8), 500_000),
         (0x183, bytes(8), 770_000), (0x281, bytes(6), 1_000_000), (0x201, bytes(4), 1_190_000))


def rig_like_log(path: Path) -> list[TimedFrame]:
    frames = []
    with RunLogWriter(path) as log:
        for k in range(N_CYCLES):
            for can_id, data, offset in CYCLE:
                t = k * 5_000_000 + offset + 110_000
                payload = data[:-1] + bytes([k]) if data else data
                tf = TimedFrame(Frame(can_id, payload), t, t, "rig")
                log.timed_frame(tf)
                frames.append(tf)
    return frames


def test_replay_onto_vcan_keeps_every_frame_and_its_timing(vcan_channel: str,
                                                           tmp_path: Path) -> None:
    frames = rig_like_log(tmp_path / "run.mcap")
    vcan_up(vcan_channel, verify=False)
    with can.Bus(interface="socketcan", channel=vcan_channel) as rx, \
            can.Bus(interface="socketcan", channel=vcan_channel) as tx:
        # A thread takes the frames as they come: the socket's receive buffer holds fewer.
        reader = can.BufferedReader()
        notifier = can.Notifier(rx, [reader])
        try:
            report = replay(tmp_path / "run.mcap", tx, ReplayOptions())
            got = []
            while (msg := reader.get_message(timeout=0.5)) is not None:
                got.append(msg)
        finally:
            notifier.stop()
    assert [Frame.from_message(m) for m in got] == [tf.frame for tf in frames]
    # The kernel's receive timestamps against the log's times, both from the first frame.
    off = [abs((m.timestamp - got[0].timestamp) - (tf.rx_ns - frames[0].rx_ns) * 1e-9)
           for m, tf in zip(got, frames, strict=True)]
    e = report.error
    assert e is not None and e.count == len(frames)
    print(f"\nvcan replay of {len(frames)} frames: send-time error p50 {e.median_s * 1e6:.1f} "
          f"us, p99 {e.p99_s * 1e6:.1f} us, max {e.max_s * 1e6:.1f} us; kernel rx time vs "
          f"log: median {sorted(off)[len(off) // 2] * 1e6:.1f} us, max {max(off) * 1e6:.1f} us")
    assert e.median_s < 1e-3 and sorted(off)[len(off) // 2] < 1e-3


def test_replay_cli_defaults_to_socketcan(vcan_channel: str, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    from rig.cli.main import main

    rig_like_log(tmp_path / "run.mcap")
    vcan_up(vcan_channel, verify=False)
    assert main(["replay", str(tmp_path / "run.mcap"), "--channel", vcan_channel,
                 "--end", "0.1"]) == 0
    assert f"socketcan {vcan_channel}: replayed 120 frames" in capsys.readouterr().out
