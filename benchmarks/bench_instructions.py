"""Instructions a 10 s rig episode executes, counted by valgrind's callgrind: a measure that the
VM's drifting speed does not move, for changes worth a few per cent.

    .venv/bin/python benchmarks/bench_instructions.py [--baseline TREE] [--episodes N] [--logged]

Counts what runs inside ``VirtualTimeMaster.run`` of the compiled build (callgrind's
``--toggle-collect`` on its C function; the episode's set-up and Python's start are left out),
over N episodes (default 3) of the bench_rig episode, per episode. ``--baseline TREE``: the
same in another checkout (for example ``git worktree add /tmp/base HEAD~3``, then its
``tools/build_compiled.py``), run first, and the ratio. Needs valgrind
(``apt-get install valgrind``) and the compiled build of each tree; about 25 s per episode.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
RUN_SYMBOL = "CPyDef_master___VirtualTimeMaster___run"


def run_episodes(n: int, logged: bool) -> None:
    """The child: ``n`` episodes of bench_rig's."""
    from bench_rig import episode_config

    from cosim.plant.fmu_plant import Plant
    from cosim.virtual.episode import run_episode
    from rig import compiled

    if not compiled.active():
        sys.exit(f"no compiled build of {compiled.ROOT}'s sources: run tools/build_compiled.py "
                 "there")
    cfg = episode_config()
    with Plant() as plant, tempfile.TemporaryDirectory() as tmp:
        for _ in range(n):
            run_episode(cfg, plant=plant, log_path=Path(tmp) / "e.mcap" if logged else None)


def count(tree: Path, n: int, logged: bool) -> float:
    """Instructions per episode in ``tree``'s sources and build."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        env = {**os.environ, "PYTHONPATH": str(tree)}
        env.pop("DIP_RIG_PURE_PYTHON", None)
        # this script's child, importing the tree's packages (PYTHONPATH comes first)
        args = [sys.executable, str(Path(__file__).resolve()), "--child", str(n)] \
            + (["--logged"] if logged else [])
        done = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                               f"--toggle-collect={RUN_SYMBOL}", *args], cwd=tree, env=env,
                              capture_output=True, text=True)
        if done.returncode != 0:
            sys.exit(f"the episodes under valgrind failed in {tree}:\n{done.stderr[-2000:]}")
        found = re.search(r"^(?:summary|totals): (\d+)", out.read_text(), re.MULTILINE)
        if found is None or int(found.group(1)) == 0:
            sys.exit(f"callgrind counted nothing inside {RUN_SYMBOL} for {tree}: is its "
                     "compiled build there?")
        return int(found.group(1)) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, help="another checkout to compare with")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--logged", action="store_true", help="every frame logged to MCAP")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        run_episodes(args.child, args.logged)
        return
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if shutil.which("valgrind") is None:
        sys.exit("valgrind is not installed: apt-get install valgrind")
    kind = "logged" if args.logged else "unlogged"
    rows = []
    if args.baseline is not None:
        rows.append((f"baseline {args.baseline}", count(args.baseline.resolve(), args.episodes,
                                                         args.logged)))
    rows.append((f"this tree {HERE}", count(HERE, args.episodes, args.logged)))
    base = rows[0][1]
    print(f"instructions per 10 s episode ({kind}, inside VirtualTimeMaster.run, "
          f"{args.episodes} episodes each)")
    for name, value in rows:
        print(f"  {value / 1e6:9.1f} M   {value / base:5.3f}x   {name}")


if __name__ == "__main__":
    main()
