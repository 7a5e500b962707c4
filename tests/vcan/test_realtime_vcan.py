"""The rig in real time on a real SocketCAN vcan, with the delays made by kernel netem.

Two 10 s runs, each judged as it came: one in one process with 5 ms on the command
and on the feedback path (``simulate --realtime --one-process``: every frame still crosses the
kernel, and the one slow CPU of User-Mode Linux is not split between two processes), for holding
the pendulum, its ISE against virtual time and the control period's jitter; one as two processes
(dip-rig simulate --realtime's launcher) with 10 ms on the command path, for what the two sides
do together: clean ends, logs that merge, the netem delay in the log, a controller that
re-simulates. Two shorter runs kill one side each. Timing bounds are the ``realtime`` kind: they
say how well this machine kept time, measured values beside them.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest
from rig_run import CONTROLLER, THETA1_AGREEMENT_DEG, real_vs_virtual_theta1

from cosim.plant.feedback_resim import resimulate_feedback
from cosim.plant.resim import resimulate_plant
from cosim.virtual.episode import EpisodeConfig, run_episode
from rig.bus.config import BusOptions
from rig.bus.frames import FOREIGN
from rig.bus.vcan import kernel_has_can, vcan_down
from rig.cli.launcher import RealtimeRun, run_realtime_processes
from rig.cli.main import main
from rig.errors import LogFormatError
from rig.logs.reader import frame_latencies_ns, read_frames, read_metadata, recover
from rig.logs.run_config import read_logged_config
from rig.replay.check import check_controller
from rig.rig_config import RigConfig

pytestmark = [pytest.mark.vcan, pytest.mark.realtime]

DELAY_S = 0.010
#: The one-process run's netem delay on each path. LQR's delay margin is 31 ms of total loop
#: delay (rig.control.delay_margin): 10 ms on each path left about 10 ms of it to the guest's
#: stalls, and a host that keeps stalling the guest costs such a loop its margin
#: (benchmarks/bench_host_stalls.py, the host's CPUs taken 10 ms in every 50 ms, two sets of
#: 5 runs: 10 / 10 ms held at 1.01-1.08x and 1.04-1.80x the ISE of virtual time, 5 / 5 ms at
#: 1.00-1.01x both times). This run judges timekeeping and agreement with virtual time, not
#: the margin (cosim.studies.delay_limits).
BOTH_PATHS_DELAY_S = 0.005
COMMAND_ID = 0x201
REPO = Path(__file__).resolve().parents[2]
# Control-period (SYNC) jitter p99 of the one-process run. Measured in UML: 0.1-1.4 ms on a
# quiet host, 0.8-1.5 ms with two CPU-bound processes on the host's two CPUs.
MAX_JITTER_P99_S = 0.0025
# The one-process run's ISE against the virtual-time episode with the same delays: measured
# 0.998-1.003x in 24 runs; a run that kept time badly but held scores higher.
MAX_ISE_RATIO = 1.5


#: Supervision of these runs: 20 control periods (100 ms). User-Mode Linux's guest now and then
#: stops for 10-50 ms (overrun events "woke late", or "busy" when it stopped while working:
#: the host did not run it); at the default 2-3 periods such a stall stops the drive safely, as
#: it should (tests/vcan/test_faults_vcan.py judges those reactions). At 10 periods a 50 ms
#: stall still did: the drive's RPDO1 watch saw 10.7 periods without a command, quick-stopped
#: and the pendulum fell (2 of 26 one-process runs fell, that one the run whose log was kept;
#: this run's CI failures, logs gone, fell in their first 2-3 s too). These runs judge
#: holding, timing and the logs, so their supervision rides out the guest's stalls: in virtual
#: time, one 30-80 ms silence of the controller is held at 20 periods; at 10, 40 ms and more
#: end in a fall.
SUPERVISION_PERIODS = 20
_WIDE = {"feedback_timeout_periods": SUPERVISION_PERIODS,
         "rpdo_timeout_periods": SUPERVISION_PERIODS, "sync_timeout_periods": SUPERVISION_PERIODS}
_WIDE_ARGV = [a for flag in ("--feedback-timeout", "--rpdo-timeout", "--sync-timeout")
              for a in (flag, str(SUPERVISION_PERIODS))]


def _episode() -> EpisodeConfig:
    return EpisodeConfig(
        controller=CONTROLLER,
        rig=RigConfig(**_WIDE).with_delay(command_s=DELAY_S), duration_s=10.0)


def _vcan_up(channel: str) -> None:
    # through the CLI, as a user would: command path only (0x201), verified by probes
    assert main(["vcan", "up", "--channel", channel, "--delay", str(DELAY_S),
                 "--command-id", hex(COMMAND_ID)]) == 0


def _needs_vcan() -> None:
    # module scope comes before conftest's per-test skip: check the same here
    if not kernel_has_can() or os.geteuid() != 0:
        pytest.skip("needs kernel CAN and root: run tests/test_uml_vcan.py (User-Mode Linux)")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RealtimeRun]:
    _needs_vcan()
    channel = f"vrt{os.getpid() % 100_000}"
    _vcan_up(channel)
    try:
        out = tmp_path_factory.mktemp("realtime") / "run.mcap"
        yield run_realtime_processes(_episode(), BusOptions(channel=channel), out)
    finally:
        vcan_down(channel)


@dataclass(frozen=True)
class OneProcessRun:
    summary: dict[str, Any]
    log: Path
    cfg: EpisodeConfig


@pytest.fixture(scope="module")
def both_delayed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[OneProcessRun]:
    """5 ms on both paths, both sides in one process (its own: it asks for SCHED_FIFO)."""
    _needs_vcan()
    channel = f"vop{os.getpid() % 100_000}"
    delay = str(BOTH_PATHS_DELAY_S)
    assert main(["vcan", "up", "--channel", channel, "--delay", delay,
                 "--feedback-delay", delay]) == 0
    try:
        log = tmp_path_factory.mktemp("one-process") / "run.mcap"
        done = subprocess.run(
            [sys.executable, "-m", "rig.cli", "simulate", "--realtime", "--one-process",
             "--channel", channel, "--delay", delay, "--feedback-delay", delay,
             "--lqr", "--duration", "10", "--json", "--out", str(log), *_WIDE_ARGV],
            cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
        assert done.returncode == 0, done.stderr
        cfg = EpisodeConfig(controller=CONTROLLER, duration_s=10.0,
                            rig=RigConfig(**_WIDE).with_delay(command_s=BOTH_PATHS_DELAY_S,
                                                              feedback_s=BOTH_PATHS_DELAY_S))
        yield OneProcessRun(json.loads(done.stdout), log, cfg)
    finally:
        vcan_down(channel)


def test_one_process_with_both_paths_delayed_holds_as_virtual_time_does(
        both_delayed: OneProcessRun, tmp_path: Path) -> None:
    s = both_delayed.summary
    pacing = s["realtime"]["both"]["pacing"]
    # what a failure needs said in one line (pytest shortens a long repr): why it ended
    assert s["stabilized"] and not s["fell"], (
        f"{s['stop_reason']} at {s['fall_time_s']} s; safe stops "
        f"{s['safety'].get('safe_stops')}; {s['controller']['syncs_skipped']} SYNCs skipped; "
        f"overruns {pacing['overrun_causes']}, the worst "
        f"{pacing['lateness']['max_s'] * 1e3:.1f} ms late")
    virtual = run_episode(both_delayed.cfg)
    assert virtual.stabilized
    assert s["ise"] < MAX_ISE_RATIO * virtual.ise, (s["ise"], virtual.ise)
    loop = s["loop_delay"]
    assert abs(loop["command"]["median_s"] - BOTH_PATHS_DELAY_S) < 1e-3
    # TPDOs queue behind each other
    assert abs(loop["feedback"]["median_s"] - BOTH_PATHS_DELAY_S) < 2e-3


def test_one_process_keeps_the_control_period(both_delayed: OneProcessRun) -> None:
    s = both_delayed.summary
    both = s["realtime"]["both"]
    pacing = both["pacing"]
    # Every 5 ms grid point of the 10 s (2000, and the first and last SYNC's alignment with the
    # run's ends: 2002 measured) has its SYNC, or is counted as skipped: a SYNC that woke late
    # skips the cycles it ran into (the guest's stalls: 0-44 measured).
    skipped = s["controller"]["syncs_skipped"]
    assert 2000 <= pacing["cycles"] + skipped <= 2002, (pacing["cycles"], skipped)
    assert skipped <= 50, skipped  # 2.5 % of the run lost to stalls
    assert s["controller"]["sync_cycles"] == pacing["cycles"]
    assert pacing["period_jitter"]["p99_s"] < MAX_JITTER_P99_S, pacing["period_jitter"]
    assert both["os_realtime"]["scheduling"] == "SCHED_FIFO 10"


def test_one_process_log_replays_bit_for_bit(both_delayed: OneProcessRun) -> None:
    check = check_controller(both_delayed.log)
    assert check.ok, check.describe()


def test_echo_timestamp_is_what_every_receiver_sees(vcan_channel: str) -> None:
    """The runner logs a sent frame's rx time from its own echo: the same kernel timestamp."""
    _vcan_up(vcan_channel)
    with (can.Bus(interface="socketcan", channel=vcan_channel, receive_own_messages=True) as a,
          can.Bus(interface="socketcan", channel=vcan_channel) as b):
        for i in range(10):
            sent = time.time()
            a.send(can.Message(arbitration_id=COMMAND_ID, data=bytes([i]), is_extended_id=False))
            echo, seen = a.recv(1.0), b.recv(1.0)
            assert echo is not None and seen is not None
            assert echo.timestamp == seen.timestamp
            assert seen.timestamp - sent > DELAY_S * 0.9


def test_both_sides_end_cleanly_and_the_logs_merge(run: RealtimeRun) -> None:
    assert run.ok, run.notes
    assert run.exit_codes == {"drive": 0, "control": 0}
    assert run.merged_log is not None
    meta = read_metadata(run.merged_log)
    assert meta["config"]["delay_made_by"] == "kernel netem"
    assert "netem" in meta["config"]["bus.qdisc"]
    assert meta["drive.summary"]["side"] == "drive" and meta["control.summary"]["side"] == "control"
    logged = read_logged_config(run.merged_log)  # replay and re-simulation can rebuild it
    assert logged.rig == _episode().rig and logged.controller == _episode().controller
    # every frame once: each side logged all it saw, the merge keeps one copy of each, with
    # its sender (the sides' copies share the kernel's rx timestamp)
    seen = {(tf.rx_ns, tf.frame) for path in run.side_logs.values() for tf in read_frames(path)}
    merged = list(read_frames(run.merged_log))
    assert len(merged) == len({(tf.rx_ns, tf.frame) for tf in merged})
    assert {(tf.rx_ns, tf.frame) for tf in merged} <= seen
    assert FOREIGN not in {tf.sender for tf in merged if tf.frame.can_id in (0x080, 0x181, 0x201)}


def test_command_latency_from_the_log_is_the_netem_delay(run: RealtimeRun) -> None:
    assert run.merged_log is not None
    latencies = frame_latencies_ns(run.merged_log, COMMAND_ID)
    assert len(latencies) > 0.9 * run.summary["controller"]["sync_cycles"]  # one per cycle
    median = statistics.median(latencies) * 1e-9
    assert abs(median - DELAY_S) < 1e-3, f"median command latency {median * 1e3:.3f} ms"
    feedback = statistics.median(frame_latencies_ns(run.merged_log, 0x181)) * 1e-9
    assert feedback < 1e-3, f"the feedback path is not delayed: {feedback * 1e3:.3f} ms"


def test_real_time_agrees_with_virtual_time(both_delayed: OneProcessRun, tmp_path: Path
                                            ) -> None:
    virtual, common, worst = real_vs_virtual_theta1(both_delayed.log, both_delayed.cfg,
                                                    tmp_path / "virtual.mcap")
    assert virtual.stabilized
    assert common >= 9990  # the same 1 ms plant grid, 10 s of it
    assert worst < THETA1_AGREEMENT_DEG, f"max |dtheta1| {worst:.4f} deg"


def test_the_controllers_own_log_replays(run: RealtimeRun) -> None:
    """The control side's log alone, as against a real drive: it holds the drive's frames too."""
    check = check_controller(run.side_logs["control"])
    assert check.ok, check.describe()
    # and its feedback is what the plant model gives for its commands (replay --plant on a
    # log without plant states: cosim.plant.feedback_resim), judged on a held run: one that a
    # stall safe-stopped ends in a fall, the cart at its end stop, which no restart from whole
    # counts follows within the tolerances
    if not run.summary["stabilized"]:
        return
    report = resimulate_feedback(run.side_logs["control"])
    assert report.ok, report.describe()
    assert report.feedback_sets > 0.8 * run.summary["controller"]["sync_cycles"], \
        report.describe()  # all but the restarts (one a horizon) and the ends


def test_the_controller_re_simulates_on_the_real_time_log(run: RealtimeRun) -> None:
    """Each side handled every frame as of its kernel rx time: the rebuilt controller answers
    the recorded feedback with the recorded commands, bit for bit and in order."""
    assert run.merged_log is not None
    check = check_controller(run.merged_log)
    assert check.ok, check.describe()
    assert check.by_id[COMMAND_ID] > 0.9 * run.summary["controller"]["sync_cycles"]
    assert check.tx_lag_ns is not None


def test_the_plant_re_simulates_bit_for_bit_on_the_drive_and_merged_logs(run: RealtimeRun
                                                                         ) -> None:
    """The drive side stepped its plant as of each frame's kernel rx time, its devices on the
    timer grid its runner started them on: the recorded commands drive a fresh plant along
    the recorded trajectory exactly, from the drive's own log and from the merged one (whose
    clock is shifted: plant_start and the plant_ahead events move with it)."""
    assert run.merged_log is not None
    for path in (run.side_logs["drive"], run.merged_log):
        plant = resimulate_plant(path)
        assert plant.states > 0.9 * run.summary["controller"]["sync_cycles"] * 5, path
        assert plant.max_state_deviation == 0.0 and plant.max_force_deviation_n == 0.0, \
            f"{path}: {plant.describe()}"


# --- killing one side ------------------------------------------------------------------------
Spawn = Callable[..., "subprocess.Popen[str]"]


@pytest.fixture
def spawn() -> Iterator[Spawn]:
    """Starts ``python -m rig.cli ARGS`` in a session of its own; whatever still runs when the
    test ends (one that failed half-way) is killed with its whole process group."""
    started: list[subprocess.Popen[str]] = []

    def start(*argv: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen([sys.executable, "-m", "rig.cli", *argv], cwd=REPO,
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()


def _wait_for(check: Callable[[], bool], what: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            pytest.fail(f"gave up waiting for {what}")
        time.sleep(0.05)


def _plant_started(log: Path) -> bool:
    try:
        return log.exists() and "plant_start" in read_metadata(log)
    except LogFormatError:  # a log being written may end inside its header: not yet
        return False


def _has_frames(log: Path) -> bool:
    try:
        return log.exists() and next(iter(read_frames(log)), None) is not None
    except LogFormatError:  # a log being written may end inside a record: not yet
        return False


def _start_both(spawn: Spawn, channel: str, tmp: Path
                ) -> tuple[subprocess.Popen[str], subprocess.Popen[str]]:
    common = ["--channel", channel, "--delay", str(DELAY_S), "--wait", "60"]
    ready = tmp / "ready"
    drive = spawn("drive", *common, "--duration", "60", "--out", str(tmp / "drive.mcap"),
                  "--ready-file", str(ready))
    _wait_for(ready.exists, "the drive side to be ready")
    control = spawn("control", *common, "--out", str(tmp / "control.mcap"))
    _wait_for(lambda: _plant_started(tmp / "drive.mcap"), "the plant to start")
    # run until both logs have flushed frames to disk: a kill must leave something to read
    _wait_for(lambda: all(_has_frames(tmp / f"{side}.mcap") for side in ("drive", "control")),
              "both sides to log frames")
    return drive, control


def _killed_log_is_readable(path: Path, tmp: Path) -> None:
    frames = list(read_frames(path))
    assert frames, f"{path} kept no frames"
    assert "config" in read_metadata(path)
    report = recover(path, tmp / f"recovered-{path.name}")
    assert not report.source_complete and report.frames == len(frames)


def test_killing_the_drive_side_stops_the_controller_cleanly(vcan_channel: str, tmp_path: Path,
                                                             spawn: Spawn) -> None:
    _vcan_up(vcan_channel)
    drive, control = _start_both(spawn, vcan_channel, tmp_path)
    drive.send_signal(signal.SIGKILL)
    drive.communicate()
    _, err = control.communicate(timeout=60)
    assert control.returncode == 1, err
    assert "dip-rig control: stopped: the drive side went silent" in err
    summary = read_metadata(tmp_path / "control.mcap")["summary"]  # closed: complete
    assert summary["log.exit"] == "ok" and '"remote_lost": true' in summary["runner"]
    _killed_log_is_readable(tmp_path / "drive.mcap", tmp_path)


def test_killing_the_controller_stops_the_drive_side_cleanly(vcan_channel: str, tmp_path: Path,
                                                             spawn: Spawn) -> None:
    _vcan_up(vcan_channel)
    drive, control = _start_both(spawn, vcan_channel, tmp_path)
    control.send_signal(signal.SIGKILL)
    control.communicate()
    _, err = drive.communicate(timeout=60)
    # the drive's own RPDO watchdog quick-stops it within a few periods; the pendulum then
    # falls, which may end the run (exit 0, a fall is a result) before the side notices the
    # silence (exit 1, after 0.5 s): either way, cleanly and with the torque off first
    assert drive.returncode in (0, 1), err
    summary = read_metadata(tmp_path / "drive.mcap")["summary"]
    assert summary["log.exit"] == "ok"
    if drive.returncode == 1:
        assert "dip-rig drive: stopped: the controller went silent" in err
    result = json.loads(summary["result"])
    causes = [s["cause"] for s in result["drive"]["safe_stops"]]
    assert causes and causes[0] in ("RPDO1 lost", "SYNC lost", "controller heartbeat lost"), \
        result["drive"]
    _killed_log_is_readable(tmp_path / "control.mcap", tmp_path)


def test_ctrl_c_stops_both_sides_cleanly_and_merges(vcan_channel: str, tmp_path: Path,
                                                   spawn: Spawn) -> None:
    _vcan_up(vcan_channel)
    out = tmp_path / "run.mcap"
    launcher = spawn("simulate", "--realtime", "--channel", vcan_channel,
                     "--delay", str(DELAY_S), "--duration", "60", "--out", str(out))
    _wait_for(lambda: _plant_started(tmp_path / "run.drive.mcap"), "the plant to start")
    _wait_for(lambda: _has_frames(tmp_path / "run.control.mcap"), "the control side to log")
    os.killpg(launcher.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole group
    stdout, stderr = launcher.communicate(timeout=60)
    assert launcher.returncode == 130, stdout + stderr
    assert "note: SIGINT: stopping both sides" in stdout
    for side in ("drive", "control"):
        summary = read_metadata(tmp_path / f"run.{side}.mcap")["summary"]
        assert summary["log.exit"] == "ok" and '"interrupted": true' in summary["runner"]
    assert read_metadata(out)["config"]["side"] == "merged"
    assert sum(1 for _ in read_frames(out)) > 0
