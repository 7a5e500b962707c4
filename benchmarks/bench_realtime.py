"""Real-time pacing and transport delay of the rig on a vcan, against python-can's send_periodic.

Needs kernel CAN and root; on a machine without (like CI), run it inside User-Mode Linux:

    tests/uml/run_in_uml.sh -t 300 -- .venv/bin/python benchmarks/bench_realtime.py

One vcan, netem 10 ms on the command path (0x201) and on the feedback path (the TPDOs):

1. the baseline: python-can's ``send_periodic`` sends SYNC every 5 ms for the same time, once
   with its thread-based task (a software timer in Python, like the rig's) and once with the
   kernel's broadcast manager (BCM, no Python in the loop) where can-bcm loads;
2. the rig: ``dip-rig simulate --realtime``'s two processes, LQR, 3 degree tilt;
3. the rig in one process (``--one-process``), as this process then asks for SCHED_FIFO and
   locked memory as the rig's sides do;
4. the floor: a bare Python loop sleeping to the same 5 ms grid in this process, at that
   scheduling (``--floor-only`` measures just this, on any machine: the host's floor, say).

Jitter is measured the same way for all: |interval - 5 ms| between the kernel receive
timestamps of consecutive SYNC frames at another socket (for the rig, the rx times in its
log, which are those timestamps). The rig's own pacing report (timer lateness, overruns) and
the transport delay per frame from the log (rx - tx) are shown next to it.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import can

from cosim.virtual.episode import EpisodeConfig
from rig.bus.config import BusOptions
from rig.bus.vcan import kernel_has_can, vcan_down, vcan_up
from rig.canopen.protocol import CobId
from rig.cli.launcher import run_realtime_processes
from rig.control.design import lqr_gains
from rig.control.linear_model import LinearModel
from rig.logs.loop_delay import LatencyStats
from rig.logs.reader import read_frames
from rig.realtime.priority import DEFAULT_PRIORITY, enter_realtime
from rig.rig_config import COMMAND_IDS, FEEDBACK_IDS, ControllerConfig, RigConfig

PERIOD_S = RigConfig().control_period_ns * 1e-9  # the rig's default, 5 ms
SYNC, COMMAND = int(CobId.SYNC), COMMAND_IDS[0]


def _jitter(rx_ns: list[int], period_ns: int) -> LatencyStats:
    return LatencyStats.of([abs(b - a - period_ns) for a, b in pairwise(rx_ns)])


def _load_bcm() -> bool:
    if Path("/sys/module/can_bcm").exists():
        return True
    release = subprocess.run(["uname", "-r"], capture_output=True, text=True).stdout.strip()
    ko = Path(f"/usr/lib/uml/modules/{release}/kernel/net/can/can-bcm.ko")
    for cmd in (["modprobe", "can-bcm"], ["insmod", str(ko)]):
        if subprocess.run(cmd, capture_output=True).returncode == 0:
            return True
    return False


def send_periodic_jitter(channel: str, duration_s: float, *, kernel: bool) -> LatencyStats:
    """python-can's send_periodic of SYNC at 5 ms, seen by another socket's kernel stamps."""
    sync = can.Message(arbitration_id=SYNC, data=b"", is_extended_id=False)
    with (can.Bus(interface="socketcan", channel=channel,
                  can_filters=[{"can_id": SYNC, "can_mask": 0x7FF}]) as rx,
          can.Bus(interface="socketcan", channel=channel) as tx):
        stamps: list[int] = []
        with warnings.catch_warnings():  # it warns that a callback means its thread task
            warnings.simplefilter("ignore", UserWarning)
            task = tx.send_periodic(sync, PERIOD_S, modifier_callback=None if kernel else
                                    (lambda msg: None))
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            msg = rx.recv(0.1)
            if msg is not None:
                stamps.append(round(msg.timestamp * 1e9))
        task.stop()
    return _jitter(stamps, round(PERIOD_S * 1e9))


@dataclass
class RigNumbers:
    held: bool
    jitter: LatencyStats  # SYNC intervals at the receivers
    pacing: dict[str, Any]  # the control side's own report
    drive_load: float | None  # the drive side's own load (None: one process)
    command: LatencyStats
    feedback: LatencyStats


def rig_run(channel: str, duration_s: float, delay_s: float, *, one_process: bool = False
            ) -> RigNumbers:
    from cosim.realtime.episode import run_realtime_episode
    from rig.realtime.priority import DEFAULT_PRIORITY

    gains = lqr_gains(LinearModel.upright())
    cfg = EpisodeConfig(controller=ControllerConfig(gains=tuple(gains.as_list())),
                        rig=RigConfig().with_delay(command_s=delay_s, feedback_s=delay_s),
                        duration_s=duration_s)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.mcap"
        if one_process:
            result, runner = run_realtime_episode(cfg, BusOptions(channel=channel),
                                                  log_path=log, rt_priority=DEFAULT_PRIORITY)
            held, pacing, drive_load = result.stabilized, runner.pacing, None
        else:
            run = run_realtime_processes(cfg, BusOptions(channel=channel), log)
            if run.merged_log is None:
                raise SystemExit(f"the rig run failed: {run.notes}")
            rt = run.summary["realtime"]
            held, pacing = run.summary["stabilized"], rt["control"]["pacing"]
            drive_load = rt["drive"]["pacing"]["load"]
            log = run.merged_log
        frames = list(read_frames(log))
    sync_rx = [tf.rx_ns for tf in frames if tf.frame.can_id == SYNC]
    return RigNumbers(
        held=held, jitter=_jitter(sync_rx, round(PERIOD_S * 1e9)),
        pacing=pacing, drive_load=drive_load,
        command=LatencyStats.of([tf.rx_ns - tf.tx_ns for tf in frames
                                 if tf.frame.can_id == COMMAND]),
        feedback=LatencyStats.of([tf.rx_ns - tf.tx_ns for tf in frames
                                  if tf.frame.can_id in FEEDBACK_IDS]))


def sleep_loop_jitter(duration_s: float) -> LatencyStats:
    """The floor under any Python loop here: a bare loop that sleeps to a 5 ms grid, its
    |interval - period| between wake-ups (monotonic clock), at this process's scheduling."""
    period_ns = round(PERIOD_S * 1e9)
    woke: list[int] = []
    due = time.monotonic_ns()
    end = due + round(duration_s * 1e9)
    while due < end:
        due += period_ns
        wait = due - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait * 1e-9)
        now = time.monotonic_ns()
        woke.append(now)
        due += (now - due) // period_ns * period_ns  # missed cycles skipped, as the rig's SYNC
    return _jitter(woke, period_ns)


def _floor_only(duration_s: float) -> None:
    granted = enter_realtime(DEFAULT_PRIORITY)
    floor = sleep_loop_jitter(duration_s)
    print(f"bare {PERIOD_S * 1e3:g} ms sleep loop, {duration_s:g} s, {granted['scheduling']}, "
          f"{granted['memory']}: |interval - period| p50 {floor.median_s * 1e3:.3f} ms, p99 "
          f"{floor.p99_s * 1e3:.3f} ms, max {floor.max_s * 1e3:.3f} ms")


def _row(name: str, s: LatencyStats, extra: str = "") -> None:
    ms = 1e3
    print(f"{name:44s} {s.median_s * ms:8.3f} {s.p99_s * ms:8.3f} {s.max_s * ms:8.3f}  {extra}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=10.0, help="seconds per measurement")
    p.add_argument("--channel", default="vcanbench")
    p.add_argument("--delay", type=float, default=0.010, help="netem delay on 0x201, s")
    p.add_argument("--floor-only", action="store_true",
                   help="only the bare sleep loop (needs no CAN: the host's floor, say)")
    args = p.parse_args()
    if args.floor_only:
        _floor_only(args.duration)
        return
    if not kernel_has_can():
        sys.exit("no kernel CAN here: run it in User-Mode Linux, "
                 "tests/uml/run_in_uml.sh -t 300 -- .venv/bin/python benchmarks/bench_realtime.py")
    bcm = _load_bcm()
    vcan_up(args.channel, command_delay_s=args.delay, feedback_delay_s=args.delay)
    try:
        thread = send_periodic_jitter(args.channel, args.duration, kernel=False)
        kernel = send_periodic_jitter(args.channel, args.duration, kernel=True) if bcm else None
        rig = rig_run(args.channel, args.duration, args.delay)
        one = rig_run(args.channel, args.duration, args.delay, one_process=True)
        floor = sleep_loop_jitter(args.duration)  # this process asked for SCHED_FIFO above
    finally:
        vcan_down(args.channel)
    print(f"vcan {args.channel}, netem {args.delay * 1e3:g} ms on the command and the feedback "
          f"path, {args.duration:g} s each; held the pendulum: two processes {rig.held}, one "
          f"process {one.held}")
    print(f"\nSYNC period jitter |interval - {PERIOD_S * 1e3:g} ms| between kernel rx "
          f"timestamps (ms){'p50':>9s} {'p99':>8s} {'max':>8s}")
    for name, numbers in (("dip-rig, two processes (plant too)", rig),
                          ("dip-rig, one process (plant too)", one)):
        pacing, late = numbers.pacing, numbers.pacing["lateness"]
        load = f"load {pacing['load'] * 100:.0f} %" + (
            f" (drive {numbers.drive_load * 100:.0f} %)" if numbers.drive_load is not None else "")
        _row(name, numbers.jitter, f"overruns {pacing['overruns']}, timer lateness p99 "
                                   f"{late['p99_s'] * 1e3:.3f} ms, {load}")
    _row("a bare 5 ms sleep loop (monotonic clock)", floor,
         "the floor: what the OS gives any loop here")
    _row("python-can send_periodic, thread task", thread, "baseline: a Python timer")
    if kernel is not None:
        _row("python-can send_periodic, kernel BCM", kernel, "baseline: no Python in the loop")
    else:
        print("python-can send_periodic, kernel BCM: can-bcm module not available")
    print(f"\ntransport delay from the rig's log, rx - tx (ms){'p50':>7s} {'p99':>8s} {'max':>8s}")
    for name, numbers in (("two processes", rig), ("one process", one)):
        _row(f"{name}: command 0x201 (netem {args.delay * 1e3:g} ms)", numbers.command)
        _row(f"{name}: feedback TPDOs (netem {args.delay * 1e3:g} ms)", numbers.feedback)


if __name__ == "__main__":
    main()
