"""A candump export as Debian's can-utils read it: ``log2asc`` turns ``dip-rig log export``'s
candump log into ASC with the run's timing intact (./dev.sh test installs can-utils)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from cosim.virtual.episode import EpisodeResult
from rig.cli.main import main
from rig.logs.reader import read_frames

LOG2ASC = shutil.which("log2asc")
# "   0.005460 1  182             Rx   d 8 89 00 00 00 1C 00 00 00"
_ASC_FRAME = re.compile(
    r"^\s*(\d+\.\d{6})\s+1\s+([0-9A-F]+)(x?)\s+Rx\s+([dr])\s+(\d)((?: [0-9A-F]{2})*)\s*$")


@pytest.mark.skipif(LOG2ASC is None, reason="log2asc not found: can-utils is not installed "
                    "(apt-get install can-utils; ./dev.sh test does)")
def test_log2asc_keeps_the_first_seconds_timing(rig_run_log: tuple[EpisodeResult, Path],
                                                tmp_path: Path) -> None:
    log = rig_run_log[1]
    candump, asc = tmp_path / "run.log", tmp_path / "run.asc"
    assert main(["log", "export", str(log), str(candump)]) == 0
    assert LOG2ASC is not None
    subprocess.run([LOG2ASC, "-I", str(candump), "-O", str(asc), "can0"], check=True,
                   capture_output=True, timeout=60)
    lines = [m for line in asc.read_text().splitlines() if (m := _ASC_FRAME.match(line))]
    frames = list(read_frames(log))
    assert len(lines) == len(frames)
    t0 = frames[0].rx_ns
    first_second = [(tf, m) for tf, m in zip(frames, lines, strict=True)
                    if tf.rx_ns - t0 < 1_000_000_000]
    assert len(first_second) > 1000
    for tf, m in first_second:
        asc_us = round(float(m[1]) * 1e6)
        # to the microsecond (candump's resolution), relative to the first frame
        assert abs(asc_us - (tf.rx_ns - t0) / 1000) <= 1.0, (tf, m[0])
        assert int(m[2], 16) == tf.frame.can_id and (m[3] == "x") == tf.frame.is_extended
        data = bytes.fromhex(m[6].replace(" ", ""))
        assert (m[4] == "r") == tf.frame.is_remote
        if not tf.frame.is_remote:
            assert int(m[5]) == len(tf.frame.data) and data == tf.frame.data
