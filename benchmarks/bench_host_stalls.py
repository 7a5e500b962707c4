"""How the one-process real-time run on a vcan holds while the host stalls its guest.

User-Mode Linux's guest stops whenever the host does not run it. On a busy host those stalls
come in bursts, and every frame in flight (netem runs on the guest's timers) and every SYNC
waits for them: the loop's delay grows by the stall. This benchmark makes such a host on
purpose and compares netem delay pairs under it, the baseline first (10 ms on each path), as
the one-process run of tests/vcan/test_realtime_vcan.py does it (LQR, 3 degrees, 10 s,
supervision at 20 periods, which rides out single stalls up to 80 ms):

    .venv/bin/python benchmarks/bench_host_stalls.py [--spin-ms 10] [--every-ms 50] [--runs 5]

The load: one SCHED_FIFO process pinned to each host CPU, spinning ``--spin-ms`` in every
``--every-ms``, each CPU ``--stagger-ms`` after the one before (``--spin-ms 0``: no load, the
quiet host). Nearly in step (the default, 4 ms) the guest loses both CPUs for ~10 ms and one
of them for 4 ms more, in every period; exactly in step, SYNC falls into step with the load and
skips one cycle a period, regularly, which does the loop far less harm. Needs root
(SCHED_FIFO) and User-Mode Linux (tests/uml/install_deps.sh). Each pair runs in one guest.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RUN_IN_UML = REPO / "tests" / "uml" / "run_in_uml.sh"
PAIRS_MS = ((10.0, 10.0), (5.0, 5.0))  # (command, feedback) netem delay; the first: baseline
SUPERVISION = "20"  # control periods, as the test's runs
_MARK = "bench_host_stalls:"


def spin(cpu: int, spin_s: float, every_s: float, start: float) -> None:
    """The load on one CPU: busy from each grid point ``start + k every_s`` for ``spin_s``."""
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    k = 0
    while True:  # until killed
        due = start + k * every_s
        if due > time.monotonic():
            time.sleep(due - time.monotonic())
        while time.monotonic() < due + spin_s:
            pass
        k += 1


def guest(command_s: float, feedback_s: float, runs: int) -> None:
    """In the guest: ``runs`` one-process real-time runs; a JSON line each."""
    from rig.bus.vcan import vcan_up
    vcan_up("vstall", command_delay_s=command_s, feedback_delay_s=feedback_s)
    for _ in range(runs):
        done = subprocess.run(
            [sys.executable, "-m", "rig.cli", "simulate", "--realtime", "--one-process",
             "--channel", "vstall", "--delay", str(command_s), "--feedback-delay",
             str(feedback_s), "--lqr", "--duration", "10", "--json", "--force",
             "--out", str(Path(tempfile.gettempdir()) / "bench_host_stalls.mcap"),
             "--feedback-timeout", SUPERVISION, "--rpdo-timeout", SUPERVISION,
             "--sync-timeout", SUPERVISION],
            cwd=REPO, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            print(_MARK, json.dumps({"error": done.stderr[-500:]}), flush=True)
            continue
        s = json.loads(done.stdout)
        pacing = s["realtime"]["both"]["pacing"]
        print(_MARK, json.dumps({
            "held": not s["fell"], "fall_time_s": s["fall_time_s"], "ise": s["ise"],
            "skipped": s["controller"]["syncs_skipped"],
            "late_max_ms": pacing["lateness"]["max_s"] * 1e3,
            "jitter_p99_ms": pacing["period_jitter"]["p99_s"] * 1e3}), flush=True)


def measure(pair_ms: tuple[float, float], runs: int, load: argparse.Namespace
            ) -> list[dict[str, Any]]:
    """One guest's runs of ``pair_ms`` with the load running on every host CPU."""
    start = time.monotonic() + 0.5
    spinners = [] if load.spin_ms <= 0 else [
        subprocess.Popen([sys.executable, __file__, "--spinner", str(cpu),
                          str(load.spin_ms / 1e3), str(load.every_ms / 1e3),
                          str(start + k * load.stagger_ms / 1e3)])
        for k, cpu in enumerate(sorted(os.sched_getaffinity(0)))]
    try:
        done = subprocess.run(
            [str(RUN_IN_UML), "-t", str(60 + 40 * runs), "-C", str(REPO), "--", sys.executable,
             __file__, "--guest", str(pair_ms[0] / 1e3), str(pair_ms[1] / 1e3), str(runs)],
            capture_output=True, text=True, check=False)
    finally:
        for p in spinners:
            p.kill()
            p.wait()
    rows = [json.loads(line.split(_MARK, 1)[1]) for line in done.stdout.splitlines()
            if line.startswith(_MARK)]
    if not rows:
        raise SystemExit(f"no runs came back from the guest:\n{done.stdout}\n{done.stderr}")
    return rows


def virtual_ise(pair_ms: tuple[float, float]) -> float:
    """The same run in virtual time: no stalls at all."""
    from cosim.virtual.episode import EpisodeConfig, run_episode
    from rig.control.design import lqr_gains
    from rig.control.linear_model import LinearModel
    from rig.rig_config import RigConfig
    periods = int(SUPERVISION)
    rig = RigConfig(feedback_timeout_periods=periods, rpdo_timeout_periods=periods,
                    sync_timeout_periods=periods).with_delay(command_s=pair_ms[0] / 1e3,
                                                        feedback_s=pair_ms[1] / 1e3)
    cfg = EpisodeConfig(controller=lqr_gains(LinearModel.upright()).controller(), rig=rig,
                        duration_s=10.0)
    return run_episode(cfg).ise


def _span(values: list[float], fmt: str) -> str:
    return "-" if not values else f"{min(values):{fmt}}-{max(values):{fmt}}"


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--spinner":
        cpu, spin_s, every_s, start = sys.argv[2:6]
        spin(int(cpu), float(spin_s), float(every_s), float(start))
        return
    if len(sys.argv) > 1 and sys.argv[1] == "--guest":
        guest(float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]))
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spin-ms", type=float, default=10.0)
    ap.add_argument("--every-ms", type=float, default=50.0)
    ap.add_argument("--stagger-ms", type=float, default=4.0)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    if args.spin_ms > 0 and os.geteuid() != 0:
        raise SystemExit("the host load needs root (SCHED_FIFO); --spin-ms 0 runs without it")
    load = (f"every host CPU spinning {args.spin_ms:g} ms in every {args.every_ms:g} ms, "
            f"{args.stagger_ms:g} ms apart" if args.spin_ms > 0 else "no host load")
    print(f"one-process real-time runs in User-Mode Linux, LQR from 3 deg, 10 s; {load}")
    print("ISE / virtual: the held runs' ISE against the same run in virtual time (no stalls)")
    print(f"{'netem delays':<22}{'held':>6}{'ISE / virtual':>16}{'SYNCs skipped':>16}"
          f"{'late max ms':>14}  falls at s")
    for pair in PAIRS_MS:
        reference = virtual_ise(pair)
        rows = measure(pair, args.runs, args)
        ok = [r for r in rows if "error" not in r]
        held = [r for r in ok if r["held"]]
        ise = [float(r["ise"]) for r in held]
        ratio = "-" if not ise else f"{min(ise) / reference:.3f}-{max(ise) / reference:.3f}x"
        falls = ", ".join(f"{r['fall_time_s']:.2f}" for r in ok if not r["held"]) or "-"
        label = f"{pair[0]:g} / {pair[1]:g} ms" + (" (base)" if pair == PAIRS_MS[0] else "")
        print(f"{label:<22}{len(held):>3}/{len(rows):<2}{ratio:>16}"
              f"{_span([float(r['skipped']) for r in ok], '.0f'):>16}"
              f"{_span([float(r['late_max_ms']) for r in ok], '.1f'):>14}  {falls}")
        for r in rows:
            if "error" in r:
                print(f"  a run failed: {r['error']}")


if __name__ == "__main__":
    main()
