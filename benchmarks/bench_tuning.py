"""A full 20 x 20 bat tuning with rig episodes: the plain serial run against the default
(exact pruning, a process per CPU), side by side, with a local Dask cluster and the paper's
linear Pade model next to them, and the paper's reported times; and the whole ``dip-rig tune``
command as a user runs it (a fresh interpreter: its start, imports, process pool, the tuning
and the best candidate's logged episode).

    .venv/bin/python benchmarks/bench_tuning.py [--delay 0.02] [--seed 3] [--no-dask] [--logged]

Baseline: ``tune_on_rig(..., prune=False, reuse=False)`` in this process, every one of the
420 fitness episodes (10 s, 3 deg tilt, true delay on the command path) run to its end, one
after another. Default: what ``dip-rig tune`` does, ``tune_on_rig`` with
``make_executor("auto")`` (exact pruning; a repeated candidate answered by its earlier
episode).
A row for as many bare plant loops (bench_rig's baseline, one per episode) shows what
stepping the FMU alone would cost. Every row must find the same best (zeta, wn), the same
best fitness and the same convergence history as the baseline; the table says whether it
did. Ratios are wall time to the baseline's (below 1: faster). One run each, all in this
script run, so a busy machine slows them alike; ``--logged`` adds the serial run with an
MCAP log of every episode. With the compiled hot path (rig.compiled) in use, the default
tuning also runs in plain Python (a child process with DIP_RIG_PURE_PYTHON=1) and must give
the same result.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import Executor
from pathlib import Path

from _timing import table
from bench_rig import bare_plant_loop

from cosim.plant.fmu_plant import Plant
from cosim.studies.paper_model import tune_paper
from cosim.virtual.episode import EpisodeConfig
from cosim.virtual.episode_runner import VirtualEpisodeRunner
from rig import compiled
from rig.rig_config import ControllerConfig
from rig.tuning.executors import InlineExecutor, make_executor, usable_cpus
from rig.tuning.tuner import TuningResult, TuningSpec, tune_on_rig

PAPER_TIMES_S = (3.928, 4.03, 11.073860)  # Table II, for its three delays


def _same(a: TuningResult, b: TuningResult) -> bool:
    return (a.zeta, a.wn, a.fitness, a.history) == (b.zeta, b.wn, b.fitness, b.history)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay", type=float, default=0.02, help="added delay, s")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--no-dask", action="store_true", help="skip the local Dask cluster run")
    ap.add_argument("--logged", action="store_true",
                    help="add the serial unpruned run with a log of every episode")
    ap.add_argument("--default-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    spec = TuningSpec(delay_s=args.delay, seed=args.seed)
    runner = VirtualEpisodeRunner(
        EpisodeConfig(controller=ControllerConfig(gains=(0.0,) * 6), duration_s=10.0))

    def run(executor: Executor, prune: bool, log_dir: Path | None = None,
            reuse: bool = True) -> TuningResult:
        return tune_on_rig(spec, runner, executor=executor, prune=prune, log_dir=log_dir,
                           reuse=reuse)

    if args.default_only:  # the plain-Python child: the default tuning, as JSON
        executor, release = make_executor("auto")
        try:
            res = run(executor, prune=True)
        finally:
            release()
        print(json.dumps([res.wall_time_s, res.zeta, res.wn, res.fitness, res.history]))
        return
    base = run(InlineExecutor(), prune=False, reuse=False)
    results: list[tuple[str, TuningResult]] = []

    def add(name: str, make: Callable[[], tuple[Executor, Callable[[], None]]],
            prune: bool = True) -> None:
        executor, release = make()
        try:
            results.append((name, run(executor, prune, reuse=prune)))
        finally:
            release()

    add("exact pruning and reuse, in-process", lambda: (InlineExecutor(), lambda: None))
    add(f"default: pruning, reuse, auto ({usable_cpus()} CPUs)", lambda: make_executor("auto"))
    add("no pruning or reuse, auto executor", lambda: make_executor("auto"), prune=False)
    if not args.no_dask:
        try:
            from distributed import LocalCluster
        except ImportError:
            print("(no dask[distributed] here: the Dask row is skipped)")
        else:
            with LocalCluster(n_workers=usable_cpus(), threads_per_worker=1, processes=True,
                              dashboard_address=None) as cluster:
                address = cluster.scheduler_address.removeprefix("tcp://")
                add(f"pruning, reuse, local Dask cluster ({usable_cpus()} workers)",
                    lambda: make_executor(f"dask://{address}"))
    if compiled.active():
        env = {**os.environ, compiled.PURE_ENV: "1"}
        out = subprocess.run([sys.executable, __file__, "--default-only", "--delay",
                              str(args.delay), "--seed", str(args.seed)], env=env, check=True,
                             capture_output=True, text=True).stdout
        wall, zeta, wn, fitness, history = json.loads(out.splitlines()[-1])
        pure_same = (zeta, wn, fitness, tuple(history)) == (base.zeta, base.wn, base.fitness,
                                                             base.history)
    command_wall, command_same = _whole_command(args.delay, args.seed, base)
    if args.logged:
        with tempfile.TemporaryDirectory() as tmp:
            results.append(("serial unpruned, every episode logged to MCAP",
                            run(InlineExecutor(), prune=False, log_dir=Path(tmp))))
    pade = tune_paper(spec.delay_s, "corrected", seed=spec.seed)
    bare_wall = _bare_loops(runner, base.evaluations)
    default = results[1][1]

    print(f"20 x 20 bat tuning, delay {spec.delay_s:g} s, seed {spec.seed}, "
          f"{base.evaluations} episodes of 10 s each; best {base.fitness:.6g} at "
          f"(zeta {base.zeta:.6f}, wn {base.wn:.6f})")
    rows = [("baseline: serial, no pruning", base.wall_time_s, "")]
    for name, res in results:
        rows.append((name, res.wall_time_s,
                     f"{base.wall_time_s / res.wall_time_s:5.2f}x faster; "
                     f"{res.pruned} pruned, {res.reused} reused; same best and history: "
                     f"{'yes' if _same(res, base) else 'NO'}"))
    if compiled.active():
        rows.append(("default, plain Python (no compiled build)", wall,
                     f"{base.wall_time_s / wall:5.2f}x faster; same best and history: "
                     f"{'yes' if pure_same else 'NO'}"))
    rows.append(("`dip-rig tune`, the whole command", command_wall,
                 f"{base.wall_time_s / command_wall:5.2f}x faster (start, imports, pool, the "
                 f"tuning, the best's log); same best and history: "
                 f"{'yes' if command_same else 'NO'}"))
    rows.append((f"{base.evaluations} bare plant loops (Plant.step)", bare_wall,
                 f"one per episode, {runner.duration_s:g} s each, in one process: "
                 f"the default tuning is {default.wall_time_s / bare_wall:.2f}x these"))
    rows.append(("paper's linear model + corrected Pade", pade.computation_s,
                 f"best {pade.fitness:.5g} at ({pade.zeta:.4f}, {pade.wn:.4f})"))
    table(rows, baseline=base.wall_time_s, unit="wall (s)")
    lo, hi = min(PAPER_TIMES_S), max(PAPER_TIMES_S)
    print(f"{'paper, Table II (its linear model, its machine)':44s} {lo:5.2f}-{hi:5.2f}")
    print(f"compiled hot path: {compiled.active() or 'none (plain Python)'}")
    speed = base.wall_time_s / default.wall_time_s
    print(f"default tuning: {default.wall_time_s:.1f} s, {speed:.2f}x the baseline's speed; "
          f"the whole `dip-rig tune` {command_wall:.1f} s (paper {lo:.1f}-{hi:.1f} s; goal 4 s "
          "here)")


def _bare_loops(runner: VirtualEpisodeRunner, n: int) -> float:
    """Wall time of ``n`` bare plant loops (bench_rig's baseline) of an episode's length from
    its start state, s: what stepping the FMU alone costs for as many episodes."""
    cfg = runner.template
    with Plant(step_ns=cfg.sim.plant_step_ns) as plant:
        steps = round(cfg.duration_s / (plant.step_ns * 1e-9))
        x0 = cfg.initial_state()
        started = time.perf_counter()
        for _ in range(n):
            bare_plant_loop(plant, x0, steps)
        return time.perf_counter() - started


def _whole_command(delay: float, seed: int, base: TuningResult) -> tuple[float, bool]:
    """Wall time of ``dip-rig tune`` as a user runs it, in a fresh interpreter, and whether it
    found the baseline's best, fitness and history."""
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "rig.cli", "tune", "--delay", str(delay),
                               "--seed", str(seed), "--out", f"{tmp}/tune.json", "--json"],
                              check=True, capture_output=True, text=True)
        wall = time.perf_counter() - started
    got = json.loads(done.stdout)
    same = (got["zeta"], got["wn"], got["fitness"], tuple(got["history"])) == (
        base.zeta, base.wn, base.fitness, base.history)
    return wall, same


if __name__ == "__main__":
    main()
