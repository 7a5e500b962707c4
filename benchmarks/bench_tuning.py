"""A full 20 x 20 bat tuning with rig episodes against the same tuning on the paper's linear
Pade model, side by side, with the paper's reported times next to them.

    .venv/bin/python benchmarks/bench_tuning.py [--delay 0.02] [--no-unlogged]

Rig, logged: every one of the 420 fitness episodes (10 s, 3 deg tilt, true delay added on the
command path) runs with its own MCAP log in a temporary folder, every frame, plant state and
controller signal written, as ``dip-rig tune`` could run them. Rig, unlogged: the tuner as it
runs by default (``tune_on_rig``). Paper model: ``tune_paper`` with the sign-corrected Pade
state, the same bat settings and seed. One core, in-process, one run each (a tuning is long
enough that the spread between runs is small against the ratios shown).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _timing import table

from cosim.studies.paper_model import tune_paper
from cosim.virtual.episode import EpisodeConfig
from cosim.virtual.episode_runner import VirtualEpisodeRunner
from rig.rig_config import ControllerConfig
from rig.tuning.tuner import TuningSpec, tune_on_rig

PAPER_TIMES_S = (3.928, 4.03, 11.073860)  # Table II, for its three delays


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay", type=float, default=0.02, help="added delay, s")
    ap.add_argument("--no-unlogged", action="store_true", help="skip the unlogged rig tuning")
    args = ap.parse_args()
    spec = TuningSpec(delay_s=args.delay)
    template = VirtualEpisodeRunner(
        EpisodeConfig(controller=ControllerConfig(gains=(0.0,) * 6), duration_s=10.0))

    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(tmp)
        logged_run = tune_on_rig(spec, template, log_dir=logs)
        logged, t_logged = logged_run.bat, logged_run.wall_time_s
        files = list(logs.glob("*.mcap"))
        log_bytes = sum(f.stat().st_size for f in files)
    t_unlogged, same = None, ""
    if not args.no_unlogged:
        unlogged = tune_on_rig(spec, template)
        t_unlogged = unlogged.wall_time_s
        agree = unlogged.history == logged.history
        same = f"same convergence as the logged run: {'yes' if agree else 'NO'}"
    pade = tune_paper(spec.delay_s, "corrected", seed=spec.seed)

    print(f"20 x 20 bat tuning, delay {spec.delay_s:g} s, seed {spec.seed}, "
          f"{logged.evaluations} evaluations each; one core")
    rows = [("rig episodes, every frame logged to MCAP", t_logged,
             f"{log_bytes / 1e6:.0f} MB in {len(files)} logs; "
             f"best {logged.best_fitness:.5g} at ({logged.best_x[0]:.4f}, "
             f"{logged.best_x[1]:.4f})")]
    if t_unlogged is not None:
        rows.append(("rig episodes, no logs (tune_on_rig)", t_unlogged, same))
    rows.append(("paper's linear model + corrected Pade", pade.computation_s,
                 f"best {pade.fitness:.5g} at ({pade.zeta:.4f}, {pade.wn:.4f})"))
    table(rows, baseline=pade.computation_s, unit="wall (s)")
    lo, hi = min(PAPER_TIMES_S), max(PAPER_TIMES_S)
    print(f"{'paper, Table II (its linear model, its machine)':44s} {lo:5.2f}-{hi:5.2f}")
    verdict = "inside" if t_logged <= hi else "outside"
    print(f"goal: the logged rig tuning within the paper's times: {t_logged:.1f} s, {verdict} "
          f"{lo:.1f}-{hi:.1f} s (ratio to the paper's slowest: {t_logged / hi:.2f})")


if __name__ == "__main__":
    main()
