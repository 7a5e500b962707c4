"""A real rig run's log through the CAN ecosystem and ``dip-rig log``: python-can plugin and BLF
round trips, info, export, recovery, and files that are not logs."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import can
import pytest

from cosim.virtual.episode import EpisodeResult
from rig.bus.frames import Frame, TimedFrame
from rig.canopen.dbc_gen import main as dbc_main
from rig.canopen.dbc_gen import render_dbc
from rig.canopen.protocol import (
    DBC_PATH,
    Scaling,
    decode_drive_tpdo1,
    decode_encoder_tpdo1,
    decode_rpdo1,
    encode_encoder_tpdo1,
)
from rig.cli.main import main
from rig.logs.can_plugin import s_to_ns
from rig.logs.export import _asc_writer
from rig.logs.reader import read_frames, read_metadata, topics
from rig.logs.run_meta import start_epoch_ns
from rig.logs.writer import RunLogWriter
from rig.rig_config import RigConfig


@pytest.fixture(scope="module")
def frames(rig_run_log: tuple[EpisodeResult, Path]) -> list[TimedFrame]:
    return list(read_frames(rig_run_log[1]))


def fields(msg: can.Message) -> tuple[object, ...]:
    return (msg.arbitration_id, bytes(msg.data), msg.dlc, msg.is_extended_id,
            msg.is_remote_frame, msg.is_error_frame, msg.is_fd)


def reader_fields(tf: TimedFrame) -> tuple[object, ...]:
    f = tf.frame
    return (f.can_id, f.data, len(f.data), f.is_extended, f.is_remote, False, False)


# -- round trips ---------------------------------------------------------------------------

def test_python_can_and_blf_see_the_frames_the_mcap_reader_returns(
        rig_run_log: tuple[EpisodeResult, Path], frames: list[TimedFrame], tmp_path: Path) -> None:
    log = rig_run_log[1]
    plugin = list(can.LogReader(log))
    assert [fields(m) for m in plugin] == [reader_fields(tf) for tf in frames]
    assert [s_to_ns(m.timestamp) for m in plugin] == [tf.rx_ns for tf in frames]  # exact

    assert main(["log", "export", str(log), str(tmp_path / "run.blf")]) == 0
    blf = list(can.LogReader(tmp_path / "run.blf"))
    assert [fields(m) for m in blf] == [reader_fields(tf) for tf in frames]
    # BLF counts ns from its header's start (the run's, to the ms); python-can reads back
    # start + offset as a float of Unix seconds, so only to its ~0.24 us there
    start = start_epoch_ns(read_metadata(log))
    assert start is not None and start > 1.6e18  # a real date: after 2020
    errors = [start + tf.rx_ns - s_to_ns(m.timestamp) for m, tf in zip(blf, frames, strict=True)]
    assert max(map(abs, errors)) <= 500


def test_a_virtual_time_export_is_dated_by_the_run_start(
        rig_run_log: tuple[EpisodeResult, Path], frames: list[TimedFrame],
        tmp_path: Path) -> None:
    log = rig_run_log[1]
    start = start_epoch_ns(read_metadata(log))
    assert start is not None
    asc = tmp_path / "run.asc"
    assert main(["log", "export", str(log), str(asc)]) == 0
    lines = asc.read_text().splitlines()
    stamp = datetime.fromtimestamp(start * 1e-9)
    date = stamp.strftime(can.ASCWriter.FORMAT_DATE.format(f"{stamp.microsecond // 1000:03d}"))
    assert lines[0] == f"date {date}"
    assert f"Begin Triggerblock {date}" in lines
    first = next(line for line in lines if " Rx " in line)
    assert float(first.split()[0]) == pytest.approx(frames[0].rx_ns * 1e-9, abs=1e-6)

    candump = tmp_path / "run.log"
    assert main(["log", "export", str(log), str(candump)]) == 0
    first_line = candump.read_text().splitlines()[0]
    t = float(first_line.split()[0].strip("()"))
    assert t == pytest.approx((start + frames[0].rx_ns) * 1e-9, abs=1.5e-6)  # us, float


@pytest.mark.parametrize("millis", [7, 38, 500])
def test_the_asc_header_date_has_three_millisecond_digits(tmp_path: Path, millis: int) -> None:
    # CANoe's ASC dates carry exactly three ms digits; python-can 4.x drops the leading zeros
    start_s = datetime(2026, 12, 15, 13, 10, 11, millis * 1000).timestamp()
    out = tmp_path / "run.asc"
    writer = _asc_writer(out, start_s)
    writer.on_message_received(can.Message(timestamp=start_s + 0.5, arbitration_id=0x80,
                                           is_extended_id=False))
    writer.stop()
    lines = out.read_text().splitlines()
    assert lines[0] == f"date Tue Dec 15 13:10:11.{millis:03d} 2026"
    assert f"Begin Triggerblock Tue Dec 15 13:10:11.{millis:03d} 2026" in lines


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_candump_and_asc_exports_hold_every_frame(
        rig_run_log: tuple[EpisodeResult, Path], frames: list[TimedFrame], tmp_path: Path,
        suffix: str) -> None:
    out = tmp_path / f"run{suffix}"
    assert main(["log", "export", str(rig_run_log[1]), str(out)]) == 0
    back = list(can.LogReader(out))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (tf.frame.can_id, tf.frame.data) for tf in frames]
    # Both keep 1 us, from the run's start (ASC: python-can reads them back from its date)
    t0 = s_to_ns(back[0].timestamp) - frames[0].rx_ns
    assert max(abs(s_to_ns(m.timestamp) - t0 - tf.rx_ns)
               for m, tf in zip(back, frames, strict=True)) <= 1000  # t0 is rounded too


def test_csv_export_decodes_with_the_dbc(rig_run_log: tuple[EpisodeResult, Path],
                                         frames: list[TimedFrame], tmp_path: Path) -> None:
    out = tmp_path / "run.csv"
    assert main(["log", "export", str(rig_run_log[1]), str(out)]) == 0
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(frames)
    # SI values (the log's scaling is the default one): 16384 counts per turn, 1 N m rated.
    rad = 2 * math.pi / 16384
    seen = set()
    for row, tf in zip(rows, frames, strict=True):
        assert int(row["rx_ns"]) == tf.rx_ns and row["sender"] == tf.sender
        if tf.frame.can_id == 0x201:
            assert row["message"] == "DRIVE_RPDO1"
            cw, torque = decode_rpdo1(tf.frame.data)
            assert int(row["DRIVE_RPDO1.Command"]) == cw & 0xF
            assert int(row["DRIVE_RPDO1.FaultReset"]) == cw >> 7 & 1
            assert float(row["DRIVE_RPDO1.TargetTorque"]) == pytest.approx(torque / 1000)
        elif tf.frame.can_id == 0x181:
            statusword, _ = decode_drive_tpdo1(tf.frame.data)
            assert int(row["DRIVE_TPDO1.OperationEnabled"]) == statusword >> 2 & 1
            seen.add(statusword)
        elif tf.frame.can_id == 0x182:
            pos, speed = decode_encoder_tpdo1(tf.frame.data)
            assert float(row["ENC_LOWER_TPDO1.PositionValue"]) == pytest.approx(pos * rad)
            assert float(row["ENC_LOWER_TPDO1.SpeedValue"]) == pytest.approx(speed * rad)
            assert row["DRIVE_RPDO1.TargetTorque"] == ""
    assert 0x1237 in seen  # the run reached operation enabled


def _odd_log(path: Path, config: bool = True) -> Path:
    """A short log of one encoder frame (1000 counts) from a rig with 4000 counts per turn."""
    rig = RigConfig(scaling=Scaling(angle_counts_per_rev=4000))
    with RunLogWriter(path) as log:
        if config:
            log.metadata("config", {"rig": rig.as_json()})
        log.frame(Frame(0x182, encode_encoder_tpdo1(1000, -2000)), 5, 6, "encoder_lower")
        log.close()
    return path


@pytest.mark.parametrize(("config", "dbc", "turns"), [
    (True, False, 0.25),  # the log's own scaling
    (False, False, 1000 / 16384),  # a log without configuration: canopen.dbc
    (True, True, 1000 / 16384),  # --dbc wins
])
def test_csv_export_decodes_with_the_logs_scaling(tmp_path: Path, config: bool, dbc: bool,
                                                  turns: float) -> None:
    log = _odd_log(tmp_path / "odd.mcap", config)
    out = tmp_path / "odd.csv"
    extra = ["--dbc", str(DBC_PATH)] if dbc else []
    assert main(["log", "export", str(log), str(out), *extra]) == 0
    with open(out, newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert float(row["ENC_LOWER_TPDO1.PositionValue"]) == pytest.approx(2 * math.pi * turns)
    assert float(row["ENC_LOWER_TPDO1.SpeedValue"]) == pytest.approx(-4 * math.pi * turns)


def test_dbc_generator_takes_a_logs_configuration(tmp_path: Path) -> None:
    log = _odd_log(tmp_path / "odd.mcap")
    out = tmp_path / "odd.dbc"
    assert dbc_main(["--log", str(log), str(out)]) == 0
    assert out.read_text() == render_dbc(RigConfig(scaling=Scaling(angle_counts_per_rev=4000)))
    assert dbc_main(["--log", str(tmp_path / "absent.mcap"), str(out)]) == 2


def test_csv_export_of_the_logged_signals(rig_run_log: tuple[EpisodeResult, Path],
                                          tmp_path: Path) -> None:
    out = tmp_path / "signals.csv"
    assert main(["log", "export", str(rig_run_log[1]), str(out), "--logged-signals"]) == 0
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 399 and {r["topic"] for r in rows} == {"/controller/command"}


# -- info ----------------------------------------------------------------------------------

def test_info_says_what_the_run_was(rig_run_log: tuple[EpisodeResult, Path],
                                    frames: list[TimedFrame],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    result, log = rig_run_log
    assert main(["log", "info", str(log), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["finished"] and info["duration_s"] == pytest.approx(2.0)
    assert {t: c["messages"] for t, c in info["channels"].items()} == topics(log)
    assert info["senders"] == {"controller": 819, "drive": 818, "encoder_lower": 419,
                               "encoder_upper": 419}
    assert info["frames_by_id"]["0x201"] == 399
    assert json.loads(info["metadata"]["config"]["controller"])["gains"] == list(
        json.loads(read_metadata(log)["config"]["controller"])["gains"])
    assert info["delays"]["loop"]["median_s"] == pytest.approx(0.00119, abs=1e-9)
    # The virtual bus counted the same frame lengths, plus the frames still on the wire at
    # the end: the log's estimate lies just below.
    assert info["bitrate"] == 500_000 and info["bitrate_from_log"]
    assert result.bus_load * 0.999 < info["bus_load"] <= result.bus_load

    assert main(["log", "info", str(log)]) == 0
    text = capsys.readouterr().out
    for needle in ("Duration: 2.000000 s", "/can/frames", "2475 messages", "controller 819",
                   "loop (SYNC -> command at drive)", "Bus load: 26.4", "fmu_sha256="):
        assert needle in text, needle


def test_info_into_a_closed_pipe_stops_quietly(rig_run_log: tuple[EpisodeResult, Path]) -> None:
    """`dip-rig log info LOG | head -1`: the reader goes away; no error, no traceback."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # before it writes: its first write meets a closed pipe
    try:
        proc = subprocess.run([sys.executable, "-m", "rig.cli", "log", "info",
                               str(rig_run_log[1])], stdout=write_end, stderr=subprocess.PIPE,
                              timeout=60, check=False)
    finally:
        os.close(write_end)
    err = proc.stderr.decode()
    assert proc.returncode == 141 and err == ""


# -- recovery ------------------------------------------------------------------------------

def test_recover_a_log_cut_short(rig_run_log: tuple[EpisodeResult, Path], frames: list[TimedFrame],
                                 tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = rig_run_log[1].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    fixed = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(cut), str(fixed)]) == 0
    assert "bytes of a cut-off chunk lost" in capsys.readouterr().out
    back = list(read_frames(fixed))
    assert 0 < len(back) < len(frames) and back == frames[: len(back)]
    assert main(["log", "info", str(fixed), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["metadata"]["recovery"]["source"] == str(cut)
    assert info["recovered"] and not info["finished"] and not info["failed"]
    assert main(["log", "info", str(fixed)]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert "recovered" in head and "not finished" not in head, head
    assert main(["replay", "--check", str(fixed)]) == 0  # what is left still re-simulates
    assert main(["log", "recover", str(cut), str(fixed)]) == 2  # no overwrite without --force
    assert "--force" in capsys.readouterr().err
    assert main(["log", "recover", str(cut), str(fixed), "--force"]) == 0


def test_recover_a_log_with_a_flipped_bit(
        rig_run_log: tuple[EpisodeResult, Path], frames: list[TimedFrame], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    damaged = bytearray(rig_run_log[1].read_bytes())
    damaged[len(damaged) // 2] ^= 0x10  # inside a chunk: the file is mostly chunks
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(damaged))
    fixed = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(bad), str(fixed)]) == 0
    assert "1 damaged chunks left out" in capsys.readouterr().out
    back = list(read_frames(fixed))
    assert 0 < len(frames) - len(back) < 400  # one 64 KiB chunk's worth, no more
    assert main(["log", "info", str(fixed)]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert "finished" in head and "recovered" in head and "1 damaged chunks" in head, head


# -- files that are not logs ---------------------------------------------------------------

def _bad_files(tmp: Path, good: Path) -> dict[str, Path]:
    data = good.read_bytes()
    out = {
        "missing": tmp / "missing.mcap",
        "empty": tmp / "empty.mcap",
        "text": tmp / "text.mcap",
        "magic only": tmp / "magic.mcap",
        "flipped chunk": tmp / "flipped.mcap",
        "a directory": tmp / "dir.mcap",
    }
    out["empty"].write_bytes(b"")
    out["text"].write_text("timestamp,id,data\n1.0,0x201,0f00\n")
    out["magic only"].write_bytes(data[:8] + b"\x00" * 3)
    damaged = bytearray(data)
    damaged[len(data) // 2] ^= 0xFF
    out["flipped chunk"].write_bytes(bytes(damaged))
    out["a directory"].mkdir()
    return out


@pytest.mark.parametrize("argv", [
    ["log", "info"], ["log", "export", "{}", "out.blf"], ["log", "export", "{}", "out.csv"],
    ["log", "recover", "{}", "fixed.mcap"], ["replay", "--interface", "virtual", "--rate", "0"],
    ["replay", "--check"], ["replay", "--plant"],
], ids=lambda a: " ".join(a).replace(" {}", ""))
def test_bad_files_give_one_line_and_exit_2_or_3(
        rig_run_log: tuple[EpisodeResult, Path], tmp_path: Path, argv: list[str],
        capsys: pytest.CaptureFixture[str]) -> None:
    for what, path in _bad_files(tmp_path, rig_run_log[1]).items():
        args = [str(tmp_path / a) if a.startswith("out") or a.startswith("fixed") else a
                for a in argv]
        args = [str(path) if a == "{}" else a for a in args]
        if "{}" not in argv:
            args.append(str(path))
        if argv[:2] == ["log", "recover"] and what == "flipped chunk":
            continue  # recovered: test_recover_a_log_with_a_flipped_bit
        # 2: a path that is no file (usage); 3: a file that is no log (runtime error)
        expected = 2 if what in ("missing", "a directory") else 3
        assert main(args) == expected, what
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "error:" in err, (what, err)
        assert not (tmp_path / "out.blf").exists() and not (tmp_path / "fixed.mcap").exists()


def test_a_python_can_log_has_frames_but_nothing_to_resimulate(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "candump.mcap"
    with can.Logger(log) as writer:
        for i in range(5):
            writer.on_message_received(can.Message(timestamp=1.7e9 + i * 1e-3,
                                                   arbitration_id=0x123, data=bytes([i])))
    assert main(["log", "info", str(log)]) == 0
    assert "assumed, --bitrate" in capsys.readouterr().out
    assert main(["replay", "--check", str(log)]) == 3  # a LogFormatError: runtime error
    assert "no 'config' metadata" in capsys.readouterr().err
