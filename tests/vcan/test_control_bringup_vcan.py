"""``dip-rig drive`` and ``dip-rig control`` as two processes on a SocketCAN vcan, the control
side bringing the drive and encoders up over SDO (the canopen library's master against the
simulated devices' SDO servers on the drive side's runner) before its loop, then holding the
pendulum for a short run. No added delay. Only what the logs and outputs say is judged.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rig.bus.vcan import vcan_down
from rig.cli.main import main
from rig.logs.reader import read_frames, read_metadata

pytestmark = [pytest.mark.vcan, pytest.mark.realtime]

REPO = Path(__file__).resolve().parents[2]


def _side(*argv: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "rig.cli", *argv], cwd=REPO,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _summary(log: Path) -> dict[str, object]:
    return {k: json.loads(v) if v[:1] in "{[" else v
            for k, v in read_metadata(log)["summary"].items()}


def _run(channel: str, tmp: Path) -> tuple[dict[str, object], dict[str, object], str, Path]:
    ready = tmp / "ready"
    common = ["--channel", channel, "--wait", "60", "--force"]
    drive = _side("drive", *common, "--duration", "3", "--out", str(tmp / "drive.mcap"),
                  "--ready-file", str(ready))
    try:
        while not ready.exists():
            assert drive.poll() is None, drive.communicate()
            subprocess.run(["sleep", "0.05"], check=True)
        # --reenable: a stall of User-Mode Linux's one CPU early in the loop may safe-stop the
        # drive (the supervision's job); this test is about the bring-up before the loop
        control = _side("control", *common, "--reenable", "--out", str(tmp / "control.mcap"))
        out, err = control.communicate(timeout=120)
        assert control.returncode == 0, err
        _, drive_err = drive.communicate(timeout=60)
        assert drive.returncode == 0, drive_err
    finally:
        if drive.poll() is None:
            drive.kill()
            drive.communicate()
    return _summary(tmp / "drive.mcap"), _summary(tmp / "control.mcap"), out, tmp / "drive.mcap"


def test_control_brings_the_drive_up_over_sdo_before_its_loop(tmp_path: Path) -> None:
    channel = f"vbu{os.getpid() % 100_000}"
    assert main(["vcan", "up", "--channel", channel, "--no-verify"]) == 0
    try:  # one run, judged as it came
        drive, control, out, drive_log = _run(channel, tmp_path)
    finally:
        vcan_down(channel)
    result = drive["result"]
    assert isinstance(result, dict)
    # the loop ran after the bring-up (whether two processes on User-Mode Linux's one CPU
    # also hold the pendulum is for test_realtime_vcan's runs to show, not this one)
    assert result["drive"]["drive_commands"] > 100, result["drive"]
    report = control["bringup"]
    assert isinstance(report, dict) and not report["started"] and report["adopted"] == []
    assert [d["node_id"] for d in report["devices"]] == [1, 2, 3]
    assert report["devices"][0]["mode_display"] == 10
    for line in ("bring-up: node 1: booted", "bring-up: node 3: configured"):
        assert line in out, out
    assert "Control side:" in out
    # over SDO before the loop: every answer before the plant started (the loop's NMT start)
    origin = drive["plant_origin_ns"]
    answers = [f.rx_ns for f in read_frames(drive_log) if 0x581 <= f.frame.can_id <= 0x583]
    assert len(answers) >= sum(len(d["written"]) for d in report["devices"])
    assert max(answers) < int(str(origin))  # metadata values are strings
