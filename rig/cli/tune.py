"""``dip-rig tune``: the bat algorithm over (zeta, wn), each fitness an episode on the rig."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rig.cli.args import (
    add_force_argument,
    add_plant_arguments,
    default_log_path,
    plant_params,
    refuse_existing,
)


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("tune", help="tune zeta/wn with the bat algorithm on rig episodes")
    add_plant_arguments(p)
    p.add_argument("--delay", type=float, default=0.02, metavar="SECONDS",
                   help="true transport delay added on the command path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--population", type=int, default=20)
    p.add_argument("--generations", type=int, default=20)
    p.add_argument("--loudness", type=float, default=0.5)
    p.add_argument("--pulse-rate", type=float, default=0.5)
    p.add_argument("--zeta-bounds", type=float, nargs=2, metavar=("LO", "HI"),
                   help="search box for the damping factor "
                        "(default: rig.control.design.ZETA_WN_BOUNDS)")
    p.add_argument("--wn-bounds", type=float, nargs=2, metavar=("LO", "HI"),
                   help="search box for the natural frequency, rad/s (default: the same)")
    p.add_argument("--duration", type=float, default=10.0, metavar="SECONDS",
                   help="episode length")
    p.add_argument("--theta1", type=float, default=3.0, metavar="DEG")
    p.add_argument("--theta2", type=float, default=3.0, metavar="DEG")
    p.add_argument("--executor", default="auto",
                   help="auto (default: a process per CPU where there are several), inline, "
                        "process[:N], or dask://HOST:PORT; the result is the same")
    p.add_argument("--out", type=Path,
                   help="results JSON (default: logs/tune-<time>.json); the best candidate's "
                        "episode log goes beside it as .mcap")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_force_argument(p)



def _tune(args: argparse.Namespace) -> int:
    from cosim.virtual.episode import EpisodeConfig
    from cosim.virtual.episode_runner import VirtualEpisodeRunner
    from rig.rig_config import ControllerConfig
    from rig.tuning.executors import make_executor
    from rig.tuning.tuner import DEFAULT_BOUNDS, TuningSpec, tune_on_rig

    zeta_lo, zeta_hi = args.zeta_bounds or DEFAULT_BOUNDS[0]
    wn_lo, wn_hi = args.wn_bounds or DEFAULT_BOUNDS[1]
    spec = TuningSpec(delay_s=args.delay, bounds=((zeta_lo, zeta_hi), (wn_lo, wn_hi)),
                      population=args.population, generations=args.generations,
                      loudness=args.loudness, pulse_rate=args.pulse_rate, seed=args.seed)
    template = EpisodeConfig(controller=ControllerConfig(gains=(0.0,) * 6),
                             params=plant_params(args), duration_s=args.duration,
                             theta1_deg=args.theta1, theta2_deg=args.theta2)
    out = args.out or default_log_path("tune").with_suffix(".json")
    refuse_existing(out, out.with_suffix(".mcap"), force=args.force)
    out.parent.mkdir(parents=True, exist_ok=True)
    executor, release = make_executor(args.executor)
    bar = None
    if sys.stderr.isatty() and not args.json:
        from tqdm import tqdm
        bar = tqdm(total=spec.generations + 1, unit="gen", leave=False)

    def progress(generation: int, best: float, x: Any) -> None:
        if bar is not None:
            bar.set_postfix_str(f"best fitness {best:.5g} at zeta={x[0]:.4f} wn={x[1]:.4f}")
            bar.update(1)
    try:
        result = tune_on_rig(spec, VirtualEpisodeRunner(template), executor=executor,
                             on_generation=progress,
                             best_log=out.with_suffix(".mcap"))
    finally:
        release()
        if bar is not None:
            bar.close()
    summary = {"delay_s": spec.delay_s, "seed": spec.seed, "population": spec.population,
               "generations": spec.generations, "bounds": spec.bounds,
               "executor": args.executor, **result.summary()}
    out.write_text(json.dumps(summary, indent=2))
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    if result.found:
        settled = result.best_episode.get("stabilized")
        print(f"Best: zeta = {result.zeta:.4f}, wn = {result.wn:.4f} rad/s, fitness (ISE) "
              f"{result.fitness:.5g}; holds the pendulum up on the rig with {spec.delay_s:g} s "
              f"of true delay ({'settled' if settled else 'not yet settled'} at the end)")
    else:
        print(f"No stabilizing gains found for a true delay of {spec.delay_s:g} s: the best "
              f"candidate (zeta = {result.zeta:.4f}, wn = {result.wn:.4f}) still falls "
              f"(fitness {result.fitness:.5g}). No static state feedback survives this delay: "
              "see `dip-rig paper` for the delay margins.")
    print(f"{result.evaluations} evaluations in {result.wall_time_s:.1f} s: {result.episodes} "
          f"episodes run ({result.reused} repeated candidates answered by their earlier "
          f"episode), {result.pruned} stopped once they could not change the result")
    print("Convergence: " + " ".join(f"{h:.4g}" for h in result.history))
    print(f"Results: {out}")
    print(f"Best candidate's log: {out.with_suffix('.mcap')}" if result.best_episode else "")
    return 0


HANDLERS = {"tune": _tune}
