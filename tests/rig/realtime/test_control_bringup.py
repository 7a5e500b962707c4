"""``dip-rig control``'s CANopen bring-up in front of its loop, on python-can's virtual bus.

The drive side (cosim.realtime.plant_side.run_drive: the simulated drive and encoders on the
real-time runner) runs in a thread, the control side (bring-up over SDO, then the loop) in the
test's own; the two-process run on a SocketCAN vcan is tests/vcan/test_control_bringup_vcan.py.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pytest
from rig_run import CONTROLLER

from cosim.realtime.plant_side import run_drive
from cosim.virtual.episode import PlantRunConfig
from rig.bus.config import BusOptions
from rig.bus.frames import FOREIGN
from rig.canopen.bringup import BringupError
from rig.canopen.protocol import Scaling
from rig.cli.main import main
from rig.logs.reader import read_frames
from rig.realtime.control_side import BringupOptions, run_control
from rig.realtime.runner import SideOutcome
from rig.replay.check import check_controller
from rig.rig_config import RigConfig

# Two runners in one process share the GIL: on a busy host one thread may miss the other's
# frames for ~15 ms, which the default supervision (2-3 control periods) rightly answers with a
# safe stop. What is checked here is the bring-up in front of the loop, not the timing (the two
# processes on a vcan use the defaults): the supervision waits 20 periods.
RIG = replace(RigConfig(), rpdo_timeout_periods=20, sync_timeout_periods=20,
              feedback_timeout_periods=20)



def _bus() -> BusOptions:
    return BusOptions(interface="virtual", channel=f"bu-{os.getpid()}-{time.monotonic_ns()}")


@dataclass
class DriveThread:
    thread: threading.Thread
    outcome: list[SideOutcome]
    log: Path

    def join(self) -> SideOutcome:
        self.thread.join(30)
        assert not self.thread.is_alive() and self.outcome
        return self.outcome[0]


@pytest.fixture
def drive_side(tmp_path: Path) -> Iterator[Any]:
    started: list[DriveThread] = []

    def start(bus: BusOptions, duration_s: float) -> DriveThread:
        n = len(started)
        ready, log = tmp_path / f"ready{n}", tmp_path / f"drive{n}.mcap"
        outcome: list[SideOutcome] = []
        run = PlantRunConfig(rig=RIG, duration_s=duration_s)
        thread = threading.Thread(target=lambda: outcome.append(run_drive(
            run, bus, log_path=log, ready_file=ready, startup_timeout_s=20.0)), daemon=True)
        thread.start()
        deadline = time.monotonic() + 20
        while not ready.exists():  # as the launcher: its bus open, the FMU loaded
            assert thread.is_alive() and time.monotonic() < deadline
            time.sleep(0.01)
        started.append(DriveThread(thread, outcome, log))
        return started[-1]

    yield start
    for d in started:
        d.thread.join(30)


def _notifier_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if "notifier" in t.name.lower()]


@pytest.mark.realtime
def test_control_brings_the_drive_up_then_holds_the_pendulum(drive_side: Any, tmp_path: Path
                                                             ) -> None:
    bus = _bus()  # one run, judged as it came
    drive = drive_side(bus, 3.0)
    lines: list[str] = []
    control_log = tmp_path / "control.mcap"
    control = run_control(RIG, CONTROLLER, bus, startup_timeout_s=20.0, log_path=control_log,
                          bringup=BringupOptions(progress=lines.append))
    done = drive.join()
    assert not _notifier_threads()  # the library's thread ended before the loop
    result = done.summary["result"]
    assert not result["fell"] and result["max_theta1_deg"] < 10, result  # held
    assert result["sim_time_s"] >= 3.0 and not result["drive"]["safe_stops"]
    assert control.stop_reason == "the drive side ended its run (drive heartbeat: stopped)"
    assert control.summary["controller"]["commands"] > 500
    report = control.summary["bringup"]
    assert [d["node_id"] for d in report["devices"]] == [1, 2, 3]
    assert not report["started"] and report["adopted"] == []  # the loop's NMT start starts
    drive_report = report["devices"][0]
    assert drive_report["mode_display"] == 10
    assert drive_report["encoder_resolution"] == [4096, 1]
    assert drive_report["gear_ratio"] == [1, 1]
    assert all(d["written"] for d in report["devices"])
    assert "node 1: booted" in lines and "node 3: configured" in " ".join(lines)
    # every SDO answer came before the plant started (the controller's NMT start)
    origin = done.summary["plant_origin_ns"]
    answers = [f.rx_ns for f in read_frames(drive.log) if 0x581 <= f.frame.can_id <= 0x583]
    assert len(answers) >= sum(len(d["written"]) for d in report["devices"])
    assert origin is not None and max(answers) < origin
    # the control side logged the bring-up too: the same SDO frames as the drive side saw,
    # its requests as sent by the bring-up, the answers as foreign
    def sdo(path: Path) -> list[tuple[int, bytes, str]]:
        return sorted((f.frame.can_id, f.frame.data, f.sender) for f in read_frames(path)
                      if 0x581 <= f.frame.can_id <= 0x603)

    on_control = sdo(control_log)
    assert [(i, d) for i, d, _ in on_control] == [(i, d) for i, d, _ in sdo(drive.log)]
    assert {s for i, _, s in on_control if i >= 0x601} == {"bringup"}
    assert {s for i, _, s in on_control if i <= 0x583} == {FOREIGN}
    assert report["frames_logged"] >= len(on_control)
    replayed = check_controller(control_log)  # the bring-up's frames come before the loop's
    assert replayed.ok, replayed.describe()


@pytest.mark.realtime
def test_a_refused_bringup_enables_nothing_and_stops_the_drive_side(drive_side: Any) -> None:
    bus = _bus()
    drive = drive_side(bus, 3.0)
    rig = replace(RIG, scaling=Scaling(motor_counts_per_rev=1024))
    with pytest.raises(BringupError) as err:
        run_control(rig, CONTROLLER, bus, startup_timeout_s=20.0, bringup=BringupOptions())
    assert str(err.value) == (
        "node 1: position encoder resolution 0x608F = 4096 increments / 1 motor revolutions, "
        "the rig's Scaling.motor_counts_per_rev = 1024: refused (cart position and velocity "
        "would be scaled wrong); make them agree")
    done = drive.join()  # told by NMT stop, it did not wait for its startup timeout
    assert done.stop_reason == "the controller stopped the network (NMT stop)"
    assert not done.remote_lost
    assert done.summary["plant_origin_ns"] is None  # never started, never enabled
    assert done.summary["result"]["drive"]["drive_commands"] == 0
    ids = {f.frame.can_id for f in read_frames(drive.log)}
    assert 0x581 in ids and not ids & {0x181, 0x281, 0x182, 0x183}  # no PDO ever sent
    assert not _notifier_threads()


def test_cli_bringup_failure_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["control", "--interface", "virtual", "--channel", f"nobody-{os.getpid()}",
                 "--wait", "0.3", "--no-log"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dip-rig control: error: node 1: no boot-up message within 0.3 s (is it "
                   "powered and on this bus at this bit rate?)"]


def test_cli_eds_needs_the_bringup(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["control", "--interface", "virtual", "--channel", "x", "--no-log",
                 "--no-bringup", "--eds", str(tmp_path)]) == 2
    assert "drop --no-bringup" in capsys.readouterr().err
    assert main(["control", "--interface", "virtual", "--channel", "x", "--no-log",
                 "--eds", str(tmp_path / "none.eds")]) == 2
    assert "does not exist" in capsys.readouterr().err

