"""The python-can side of MCAP run logs: the .mcap plugin (can.Logger, can.LogReader, the
logger and player CLIs), timestamp conversion, and export to candump/ASC/BLF and CSV."""

from __future__ import annotations

import csv
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from rig.bus.frames import Frame, TimedFrame
from rig.errors import ConfigError, LogFormatError, ProtocolError
from rig.logs import reader as mcap_read
from rig.logs.can_plugin import McapReader, McapWriter, ns_to_s, s_to_ns
from rig.logs.export import export_frames, export_signals_csv
from rig.logs.writer import RunLogWriter

EPOCH_S = 1_700_000_000


def python_can_messages() -> list[can.Message]:
    """Every classic frame shape python-can has, at us-resolution epoch timestamps."""
    rng = random.Random(5)
    out = []
    for i in range(400):
        ts = (EPOCH_S * 1_000_000 + i * 1_013 + rng.randrange(1000)) / 1e6
        kind = i % 8
        ext = kind in (1, 5)
        msg = can.Message(
            timestamp=ts,
            arbitration_id=rng.randrange(1 << (29 if ext else 11)),
            is_extended_id=ext,
            is_remote_frame=kind == 2,
            is_error_frame=kind == 3,
            dlc=rng.randrange(9) if kind == 2 else None,
            data=None if kind == 2 else rng.randbytes(rng.randrange(9)),
            channel=(0, "vcan0", None, 1)[i % 4],
        )
        out.append(msg)
    return out


def fields(msg: can.Message) -> tuple[object, ...]:
    return (msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
            msg.is_error_frame, msg.dlc, bytes(msg.data), msg.channel)


def rig_frames(n: int, t0_ns: int = 0) -> list[TimedFrame]:
    rng = random.Random(9)
    out = []
    for i in range(n):
        ext = i % 5 == 0
        remote = i % 13 == 0
        frame = Frame(rng.randrange(1 << (29 if ext else 11)),
                      b"" if remote else rng.randbytes(rng.randrange(9)), ext, remote)
        tx = t0_ns + i * 700_013 + rng.randrange(997)
        out.append(TimedFrame(frame, tx, tx + 123_457 + rng.randrange(1000), "drive"))
    return out


def write_rig_log(path: Path, frames: list[TimedFrame]) -> None:
    with RunLogWriter(path) as log:
        for tf in frames:
            log.timed_frame(tf)
        log.signals("/ctrl/command", 10, {"torque_nm": 0.25, "force_n": -3.5})
        log.signals("/enc/angles", 11, {"theta1": 1e-3, "theta2": float("nan")})
        log.signals("/ctrl/command", 12, {"force_n": 1.0, "torque_nm": 2.0})


# -- timestamps ----------------------------------------------------------------------------

def test_timestamps_round_trip_exactly_at_microsecond_resolution() -> None:
    rng = random.Random(1)
    for _ in range(20000):
        us = rng.randrange(0, 4_000_000_000 * 1_000_000)  # up to year 2096
        t = us / 1e6
        assert s_to_ns(t) == us * 1000
        assert ns_to_s(s_to_ns(t)) == t
    for _ in range(20000):  # run-clock times at ns resolution
        ns = rng.randrange(0, 4_000_000 * 1_000_000_000)
        assert s_to_ns(ns_to_s(ns)) == ns
    assert s_to_ns(0.0) == 0 and s_to_ns(1e-9) == 1
    with pytest.raises(LogFormatError):
        s_to_ns(float("nan"))


# -- the plugin ----------------------------------------------------------------------------

def test_python_can_finds_the_plugin_for_mcap(tmp_path: Path) -> None:
    writer = can.Logger(tmp_path / "x.mcap")
    assert isinstance(writer, McapWriter)
    writer.stop()
    with can.LogReader(tmp_path / "x.mcap") as reader:
        assert isinstance(reader, McapReader)


def test_logger_and_log_reader_round_trip_bit_identical(tmp_path: Path) -> None:
    path = tmp_path / "py.mcap"
    messages = python_can_messages()
    with can.Logger(path) as writer:
        for msg in messages:
            writer(msg)
    back = list(can.LogReader(path))
    assert [fields(m) for m in back] == [fields(m) for m in messages]
    # The same file as the rig writes: tx = rx = the message time, error frames skipped.
    frames = list(mcap_read.read_frames(path))
    kept = [m for m in messages if not m.is_error_frame]
    assert [(tf.tx_ns, tf.rx_ns) for tf in frames] == [
        (s_to_ns(m.timestamp), s_to_ns(m.timestamp)) for m in kept]
    assert [tf.frame.can_id for tf in frames] == [m.arbitration_id for m in kept]
    assert mcap_read.read_metadata(path)["source"]["python_can"] == can.__version__


def test_a_rig_log_reads_in_python_can(tmp_path: Path) -> None:
    path = tmp_path / "rig.mcap"
    frames = rig_frames(600)
    write_rig_log(path, frames)
    back = list(can.LogReader(path))
    assert len(back) == len(frames)
    for msg, tf in zip(back, frames, strict=True):
        assert s_to_ns(msg.timestamp) == tf.rx_ns
        assert Frame.from_message(msg) == tf.frame
        assert msg.channel == "can0"


def test_the_plugin_refuses_what_the_format_cannot_hold(tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        McapWriter(tmp_path / "a.mcap", append=True)
    writer = McapWriter(tmp_path / "b.mcap", bitrate=500000)  # bus options are ignored
    with pytest.raises(ProtocolError):
        writer(can.Message(arbitration_id=1, is_fd=True, data=bytes(12)))
    writer.stop()
    with open(tmp_path / "b.mcap", "rb") as f, pytest.raises(ConfigError):
        McapReader(f)  # type: ignore[arg-type]


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_can_logger_cli_writes_a_complete_log(tmp_path: Path) -> None:
    path = tmp_path / "cli.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "virtual", "-c", "rig-test", "-f", str(path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        # Ctrl-C as a terminal gives it: a shell's background job (`./.ci/run &`) starts with
        # SIGINT ignored, the logger inherits that and never stops (hung 20 s in such a run)
        preexec_fn=_sigint_default)
    try:
        deadline = time.monotonic() + 20
        while not (path.exists() and path.stat().st_size > 0) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)  # past Logger() into the receive loop
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None  # finished: footer and index
    assert mcap_read.read_metadata(path)["summary"]["log.exit"] == "ok"


def test_can_player_cli_replays_a_rig_log(tmp_path: Path) -> None:
    path = tmp_path / "replay.mcap"
    write_rig_log(path, rig_frames(30))
    done = subprocess.run(
        [sys.executable, "-m", "can.player", "-i", "virtual", "-c", "rig-test",
         "--ignore-timestamps", "-g", "0", "-v", "-v", "-v", str(path)],
        capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    assert sum("Timestamp:" in line for line in done.stdout.splitlines()) == 30


# -- export --------------------------------------------------------------------------------

@pytest.mark.parametrize(("t0_ns", "tolerance_ns"), [
    (0, 1),  # run clock: BLF's 1 ns, python-can truncates
    (EPOCH_S * 1_000_000_000, 250),  # epoch: a float second holds ~240 ns here
])
def test_blf_export_round_trips_frames(tmp_path: Path, t0_ns: int, tolerance_ns: int) -> None:
    log = tmp_path / "run.mcap"
    frames = rig_frames(500, t0_ns)
    write_rig_log(log, frames)
    assert export_frames(log, tmp_path / "run.blf") == len(frames)
    back = list(can.BLFReader(tmp_path / "run.blf"))
    assert [Frame.from_message(m) for m in back] == [tf.frame for tf in frames]
    assert [m.dlc for m in back] == [len(tf.frame.data) for tf in frames]
    errors = [abs(s_to_ns(m.timestamp) - tf.rx_ns) for m, tf in zip(back, frames, strict=True)]
    assert max(errors) <= tolerance_ns


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_candump_and_asc_exports_read_back(tmp_path: Path, suffix: str) -> None:
    log = tmp_path / "run.mcap"
    frames = rig_frames(200, 1_000_000)
    write_rig_log(log, frames)
    out = tmp_path / f"run{suffix}"
    assert export_frames(log, out) == len(frames)
    back = list(can.LogReader(out))
    assert [Frame.from_message(m) for m in back] == [tf.frame for tf in frames]
    # Both keep 1 us; ASC counts from the first frame.
    first = back[0].timestamp if suffix == ".asc" else 0.0
    offset = frames[0].rx_ns if suffix == ".asc" else 0
    errors = [abs(s_to_ns(m.timestamp - first) - (tf.rx_ns - offset))
              for m, tf in zip(back, frames, strict=True)]
    assert max(errors) <= 1000


def test_export_refuses_an_unknown_suffix(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    write_rig_log(log, rig_frames(3))
    with pytest.raises(ConfigError, match="suffix"):
        export_frames(log, tmp_path / "run.pcap")


def test_export_signals_csv(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    write_rig_log(log, rig_frames(10))
    out = tmp_path / "signals.csv"
    assert export_signals_csv(log, out) == 3
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows == [
        ["topic", "t_ns", "torque_nm", "force_n", "theta1", "theta2"],
        ["/ctrl/command", "10", "0.25", "-3.5", "", ""],
        ["/enc/angles", "11", "", "", "0.001", "nan"],
        ["/ctrl/command", "12", "2", "1", "", ""],
    ]
    assert export_signals_csv(log, out, topics=["/enc/angles"]) == 1
    with pytest.raises(LogFormatError):
        export_signals_csv(log, out, topics=["/absent"])
    assert os.path.getsize(out) > 0


def test_a_damaged_log_fails_early_and_leaves_no_export(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(random.Random(2).randbytes(3000))
    with pytest.raises(LogFormatError, match="not an MCAP file"):
        can.LogReader(junk)
    log = tmp_path / "run.mcap"
    write_rig_log(log, rig_frames(2000))
    data = bytearray(log.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside a chunk of frames
    log.write_bytes(bytes(data))
    with pytest.raises(LogFormatError):
        export_frames(log, tmp_path / "run.blf")
    assert not (tmp_path / "run.blf").exists()
