"""Output files are whole or absent (rig.logs.output_file), alone and in the exports and the
recovery that use it: a write that fails part way leaves no file, or the one that was there."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rig.cli.main import main
from rig.errors import LogFormatError
from rig.logs.dbc_export import export_dbc_csv
from rig.logs.export import export_frames, export_signals_csv
from rig.logs.output_file import whole_or_absent
from rig.logs.reader import recover


class _Failed(Exception):
    pass


def _write_then_fail(path: Path, exc: BaseException) -> None:
    before = path.read_text() if path.exists() else None
    with whole_or_absent(path) as partial, partial.open("w") as f:
        f.write("half of it")
        f.flush()
        # written, beside a path that is still what it was
        assert partial.read_text() == "half of it"
        assert (path.read_text() if path.exists() else None) == before
        raise exc


@pytest.mark.parametrize("exc", [_Failed("disk full"), KeyboardInterrupt()])
def test_a_failed_write_leaves_no_file(tmp_path: Path, exc: BaseException) -> None:
    out = tmp_path / "out.csv"
    with pytest.raises(type(exc)):
        _write_then_fail(out, exc)
    assert os.listdir(tmp_path) == []


def test_a_failed_write_leaves_an_existing_file_as_it_was(tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    out.write_text("the earlier export")
    with pytest.raises(_Failed):
        _write_then_fail(out, _Failed())
    assert os.listdir(tmp_path) == ["out.csv"] and out.read_text() == "the earlier export"


def test_a_whole_write_replaces_the_file_and_leaves_nothing_else(tmp_path: Path) -> None:
    out = tmp_path / "out.blf"
    out.write_text("old")
    with whole_or_absent(out) as partial:
        assert partial.parent == tmp_path and partial.name.endswith(".blf")
        partial.write_text("new")
    assert os.listdir(tmp_path) == ["out.blf"] and out.read_text() == "new"


def test_a_symlink_keeps_pointing_at_the_file_it_names(tmp_path: Path) -> None:
    (tmp_path / "real").mkdir()
    real = tmp_path / "real" / "out.csv"
    real.write_text("old")
    link = tmp_path / "link.csv"
    link.symlink_to(real)
    with whole_or_absent(link) as partial:
        partial.write_text("new")
    assert link.is_symlink() and real.read_text() == "new"


@pytest.fixture
def damaged_log(rig_log: Path, tmp_path: Path) -> Path:
    """A real rig run's log with one flipped byte in the middle, inside a chunk: the exports
    write a good part of their output before they find the damage."""
    data = bytearray(rig_log.read_bytes())
    data[len(data) // 2] ^= 0xFF
    log = tmp_path / "run.mcap"
    log.write_bytes(bytes(data))
    return log


@pytest.mark.parametrize("name", ["out.log", "out.asc", "out.blf", "signals.csv", "dbc.csv"])
def test_an_export_that_fails_part_way_keeps_the_earlier_file(damaged_log: Path, tmp_path: Path,
                                                              name: str) -> None:
    out = tmp_path / name
    out.write_text("the earlier export")
    export = {"signals.csv": export_signals_csv, "dbc.csv": export_dbc_csv}.get(name,
                                                                                export_frames)
    with pytest.raises(LogFormatError):
        export(damaged_log, out)
    assert out.read_text() == "the earlier export"
    assert sorted(os.listdir(tmp_path)) == sorted([name, damaged_log.name])


def test_a_recovery_that_finds_no_frames_leaves_no_file(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(200))
    with pytest.raises(LogFormatError):
        recover(junk, tmp_path / "fixed.mcap")
    assert os.listdir(tmp_path) == ["junk.mcap"]


def test_the_commands_still_refuse_an_existing_file_without_force(
        damaged_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.log"
    out.write_text("keep me")
    assert main(["log", "export", str(damaged_log), str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_text() == "keep me"
