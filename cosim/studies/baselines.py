"""Other optimizers on the same rig fitness and budget as the bat tuner, over several seeds.

* ``bat`` (ours, :func:`rig.tuning.tuner.tune_on_rig`);
* ``niapy-bat``: niapy's ``BatAlgorithm``, an independent implementation, with the same
  population, evaluation budget, loudness, pulse rate, alpha, gamma and frequency range.
  It is not Yang's algorithm to the letter (it accepts when rand > A, not rand < A; walks
  locally when rand < r, not rand > r; and its local step is 0.1 N(0, 1) A), so it checks the
  method, not our code line by line;
* ``differential-evolution``: scipy's, population 20 (popsize 10 x 2 variables), as many
  generations as fit the budget, no early stop, no polishing (which would spend episodes
  outside the budget);
* ``lqr``: no tuning, the fixed LQR gains' fitness (one episode; the same for every seed).

Every fitness is :func:`rig.tuning.tuner.episode_fitness` on the same template episode with the same
true delay; each run's evaluations are counted, not assumed.
"""

from __future__ import annotations

import functools
import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from cosim.studies.rig_eval import lqr_controller
from cosim.virtual.episode import EpisodeConfig
from cosim.virtual.episode_runner import VirtualEpisodeRunner
from rig.tuning.tuner import (
    DEFAULT_BOUNDS,
    TuningSpec,
    episode_fitness,
    fitness_of,
    tune_on_rig,
)

Method = Literal["bat", "niapy-bat", "differential-evolution", "lqr"]
METHODS: tuple[Method, ...] = ("bat", "niapy-bat", "differential-evolution", "lqr")


@dataclass(frozen=True)
class BaselineRun:
    method: Method
    seed: int
    best_fitness: float
    zeta: float | None  # None for LQR
    wn: float | None
    evaluations: int  # fitness evaluations made (the bat may answer a repeat without an episode)
    wall_time_s: float


@dataclass(frozen=True)
class BaselineSummary:
    method: Method
    runs: tuple[BaselineRun, ...]

    @property
    def fitnesses(self) -> list[float]:
        return [r.best_fitness for r in self.runs]

    @property
    def mean(self) -> float:
        return statistics.fmean(self.fitnesses)

    @property
    def spread(self) -> float:
        """Sample standard deviation over seeds (0 for one run)."""
        f = self.fitnesses
        return statistics.stdev(f) if len(f) > 1 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"method": self.method, "mean": self.mean, "spread": self.spread,
                "min": min(self.fitnesses), "max": max(self.fitnesses),
                "runs": [dict(r.__dict__) for r in self.runs]}


class _Counted:
    """The rig fitness, counting its calls (an optimizer's own count is not trusted)."""

    def __init__(self, template: EpisodeConfig, added_delay_s: float) -> None:
        self._fitness = functools.partial(episode_fitness, VirtualEpisodeRunner(template),
                                          added_delay_s)
        self.calls = 0

    def __call__(self, x: Any) -> float:
        self.calls += 1
        return self._fitness((float(x[0]), float(x[1])))


def _ours(template: EpisodeConfig, spec: TuningSpec) -> BaselineRun:
    r = tune_on_rig(spec, VirtualEpisodeRunner(template))
    return BaselineRun("bat", spec.seed, r.fitness, r.zeta, r.wn, r.evaluations, r.wall_time_s)


def _niapy(template: EpisodeConfig, spec: TuningSpec) -> BaselineRun:
    from niapy.algorithms.basic import BatAlgorithm
    from niapy.problems import Problem
    from niapy.task import Task

    fitness = _Counted(template, spec.delay_s)

    class _RigProblem(Problem):  # niapy is untyped: Problem is Any
        def _evaluate(self, x: Any) -> float:
            return fitness(x)

    lo, hi = zip(*spec.bounds, strict=True)
    budget = spec.population * (spec.generations + 1)
    task = Task(problem=_RigProblem(dimension=2, lower=list(lo), upper=list(hi)),
                max_evals=budget)
    algo = BatAlgorithm(population_size=spec.population, loudness=spec.loudness,
                        pulse_rate=spec.pulse_rate, alpha=0.9, gamma=0.9, min_frequency=0.0,
                        max_frequency=2.0, seed=spec.seed)
    started = time.perf_counter()
    best_x, best_f = algo.run(task)
    return BaselineRun("niapy-bat", spec.seed, float(best_f), float(best_x[0]),
                       float(best_x[1]), fitness.calls, time.perf_counter() - started)


def _differential_evolution(template: EpisodeConfig, spec: TuningSpec) -> BaselineRun:
    from scipy.optimize import differential_evolution

    fitness = _Counted(template, spec.delay_s)
    popsize = max(1, spec.population // 2)  # scipy's population is popsize x 2 variables
    started = time.perf_counter()
    res = differential_evolution(fitness, list(spec.bounds), popsize=popsize,
                                 maxiter=spec.generations, tol=0.0, atol=0.0, polish=False,
                                 seed=spec.seed, updating="deferred")
    return BaselineRun("differential-evolution", spec.seed, float(res.fun), float(res.x[0]),
                       float(res.x[1]), fitness.calls, time.perf_counter() - started)


def _lqr(template: EpisodeConfig, spec: TuningSpec) -> BaselineRun:
    started = time.perf_counter()
    result = VirtualEpisodeRunner(template).run(lqr_controller(template), spec.delay_s)
    return BaselineRun("lqr", spec.seed, fitness_of(result, template.duration_s), None, None, 1,
                       time.perf_counter() - started)


_RUNNERS: dict[Method, Callable[[EpisodeConfig, TuningSpec], BaselineRun]] = {
    "bat": _ours, "niapy-bat": _niapy, "differential-evolution": _differential_evolution,
    "lqr": _lqr}


def run_baselines(template: EpisodeConfig, delay_s: float, seeds: int, *,
                  population: int = 20, generations: int = 20,
                  methods: tuple[Method, ...] = METHODS,
                  reuse: Mapping[tuple[str, int], BaselineRun] | None = None,
                  on_run: Callable[[BaselineRun], None] | None = None
                  ) -> list[BaselineSummary]:
    """Every method for seeds 0..seeds-1 on ``template`` with ``delay_s`` added (s).

    ``reuse``: runs already made with this very template, delay and budget (the report's own
    bat tuning, say), keyed by (method, seed), taken instead of running them again.
    """
    out = []
    for method in methods:
        runs = []
        for seed in range(1 if method == "lqr" else seeds):
            spec = TuningSpec(delay_s=delay_s, bounds=DEFAULT_BOUNDS, population=population,
                              generations=generations, seed=seed)
            run = (reuse or {}).get((method, seed)) or _RUNNERS[method](template, spec)
            runs.append(run)
            if on_run is not None:
                on_run(run)
        out.append(BaselineSummary(method, tuple(runs)))
    return out


def bat_run_of(result: Any, seed: int) -> BaselineRun:
    """A TuningResult as a BaselineRun of ``bat``."""
    return BaselineRun("bat", seed, float(result.fitness), float(result.zeta),
                       float(result.wn), int(result.evaluations), float(result.wall_time_s))


def describe_spread(summary: BaselineSummary) -> str:
    f = np.asarray(summary.fitnesses)
    return (f"{summary.mean:.4g} +- {summary.spread:.2g} (min {f.min():.4g}, max {f.max():.4g},"
            f" {len(f)} run{'s' if len(f) > 1 else ''})")
