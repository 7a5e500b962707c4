"""Tune the paper's two variables (damping factor, natural frequency) with the bat algorithm,
each fitness evaluation a whole episode on the rig with the true transport delay.

Fitness: the integral of squared error of the six states over the episode (``EpisodeResult.
ise``, from a 3 degree tilt by default). An episode that falls ends there and scores
``FALL_PENALTY * (2 - t_fall / duration)``, in [1000, 2000]: worse than any episode that
stays up (whose ISE is far below 1000), and the sooner it falls the worse, so the swarm is
still pulled towards the candidates that hold on longest. Gains that cannot be placed (the
dominant pair on a pendulum pole) score ``INVALID_PENALTY``.

``delay_s`` is the latency added on the command path; the bus adds its own transmission
times (about 1.2 ms at 500 kbit/s), which the loop also really has.

Exact pruning (``prune=True``, the default): the bat says, per candidate, the fitness above
which the candidate cannot change the run (rig.tuning.bat.bat_minimize, ``evaluate_bounded``).
An episode's running ISE never decreases, and a fall scores at least FALL_PENALTY, so once the
running ISE passes a bound below FALL_PENALTY the episode's fitness is sure to end above it:
the episode stops there and reports min(ISE so far, FALL_PENALTY), marked pruned. The best,
its fitness, the history and every acceptance are those of the unpruned run.

Reuse (``reuse=True``, the default): on a deterministic runner a candidate that was evaluated
before (the flights often end on the same corner of the box) is answered by its earlier
episode, exact or pruned below the bound it now has (rig.tuning.memo); ``reused`` counts them.

The best candidate's episode (logged, its loop delay measured: what the tuning reports) waits
for the last generation to know the best. On a local process pool and a deterministic runner
it runs during the last generation instead, for the best so far, beside that generation's
(short, mostly pruned) episodes; it is kept when the last generation leaves the best where it
was, and run again for the new best otherwise (``final_run_early`` says which).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.control.design import ZETA_WN_BOUNDS, place_gains
from rig.control.linear_model import LinearModel
from rig.errors import ConfigError
from rig.plant_params import PlantParams
from rig.rig_config import ControllerConfig
from rig.tuning.bat import BatResult, bat_minimize
from rig.tuning.episode_runner import EpisodeOutcome, EpisodeRunner
from rig.tuning.executors import InlineExecutor
from rig.tuning.memo import Candidate, FitnessMemo, Job

FALL_PENALTY = 1000.0
INVALID_PENALTY = 3000.0
DEFAULT_BOUNDS = ZETA_WN_BOUNDS


@dataclass(frozen=True)
class TuningSpec:
    delay_s: float = 0.02
    bounds: tuple[tuple[float, float], tuple[float, float]] = DEFAULT_BOUNDS
    population: int = 20
    generations: int = 20
    loudness: float = 0.5
    pulse_rate: float = 0.5
    seed: int = 0


@dataclass(frozen=True)
class TuningResult:
    found: bool  # the best candidate keeps the pendulum up on the rig for the whole episode
    zeta: float
    wn: float
    fitness: float
    gains: tuple[float, ...]
    history: tuple[float, ...]
    evaluations: int
    wall_time_s: float
    best_episode: dict[str, Any]
    bat: BatResult
    pruned: int = 0  # evaluations whose episode was stopped early (exact pruning)
    reused: int = 0  # evaluations answered by an earlier episode of the same candidate
    final_run_early: bool = False  # best_episode ran during the last generation (module doc)

    @property
    def episodes(self) -> int:
        """Fitness episodes run (the best candidate's logged one not counted)."""
        return self.evaluations - self.reused

    def summary(self) -> dict[str, Any]:
        return {"found": self.found, "zeta": self.zeta, "wn": self.wn, "fitness": self.fitness,
                "gains": list(self.gains), "history": list(self.history),
                "evaluations": self.evaluations, "episodes": self.episodes,
                "pruned": self.pruned, "reused": self.reused,
                "final_run_early": self.final_run_early,
                "wall_time_s": self.wall_time_s,
                "best_episode": self.best_episode}


def controller_for(params: PlantParams, max_force_n: float, zeta: float, wn: float
                   ) -> ControllerConfig:
    """The pole-placement controller (zeta, wn) for this plant, saturated at ``max_force_n``."""
    return place_gains(upright_model(params), zeta, wn).controller(max_force_n)


@functools.lru_cache(maxsize=16)
def upright_model(params: PlantParams) -> LinearModel:
    """LinearModel.upright(params), made once per plant (and its eigenvalues with it): every
    candidate of a tuning places its poles on the same model."""
    return LinearModel.upright(params)


def runner_controller(runner: EpisodeRunner, zeta: float, wn: float) -> ControllerConfig:
    return controller_for(runner.params, runner.max_force_n, zeta, wn)


def episode_fitness(runner: EpisodeRunner, added_delay_s: float, x: tuple[float, float],
                    log_dir: Path | None = None) -> float:
    """Fitness of (zeta, wn): one episode on ``runner`` with those gains and the delay.

    With ``log_dir``, every episode writes its own MCAP log there (named by its candidate).
    """
    return bounded_episode_fitness(runner, added_delay_s, (x, None), log_dir)[0]


def bounded_episode_fitness(runner: EpisodeRunner, added_delay_s: float,
                            job: tuple[tuple[float, float], float | None],
                            log_dir: Path | None = None) -> tuple[float, bool]:
    """``(fitness, False)`` of the candidate ``job[0]``, or ``(lower, True)`` with
    fitness >= lower > ``job[1]`` when the episode was stopped early (the bound is a float
    or None)."""
    (zeta, wn), bound = (float(job[0][0]), float(job[0][1])), job[1]
    try:
        controller = runner_controller(runner, zeta, wn)
    except ConfigError:
        return INVALID_PENALTY, False
    log = log_dir / f"zeta{zeta:.9f}-wn{wn:.9f}.mcap" if log_dir is not None else None
    # above FALL_PENALTY a fall could still score below the bound: no pruning there
    ise_bound = bound if bound is not None and bound < FALL_PENALTY else None
    if ise_bound is None:
        result = runner.run(controller, added_delay_s, log_path=log)
    else:
        result = runner.run(controller, added_delay_s, log_path=log, ise_bound=ise_bound)
    if result.pruned:
        return min(float(result.ise), FALL_PENALTY), True
    return fitness_of(result, runner.duration_s), False


def final_episode(runner: EpisodeRunner, added_delay_s: float, x: Candidate,
                  log_path: Path | None) -> EpisodeOutcome | None:
    """The episode a tuning reports for its best candidate ``x``: logged to ``log_path``
    (when given), its loop delay measured; None when x's gains cannot be placed."""
    try:
        controller = runner_controller(runner, x[0], x[1])
    except ConfigError:
        return None
    return runner.run(controller, added_delay_s, log_path=log_path, measure_delay=True)


def _candidate(x: np.ndarray) -> Candidate:
    return float(x[0]), float(x[1])


def _limit(bound: float | None) -> float:
    return float("inf") if bound is None else bound


def fitness_of(result: EpisodeOutcome, duration_s: float) -> float:
    if result.fell:
        return FALL_PENALTY * (2.0 - (result.fall_time_s or 0.0) / duration_s)
    return float(result.ise)


def tune_on_rig(spec: TuningSpec, runner: EpisodeRunner, *, executor: Executor | None = None,
                on_generation: Callable[[int, float, np.ndarray], None] | None = None,
                best_log: Path | None = None, log_dir: Path | None = None,
                prune: bool = True, reuse: bool = True) -> TuningResult:
    """Run the bat algorithm with ``runner``'s episodes as fitness, ``spec.delay_s`` added on
    the command path of each.

    ``best_log``: the MCAP log of the best candidate's final episode; ``log_dir``: a log of
    every fitness episode (what the tuning benchmark measures; pruned episodes' logs end
    where they were stopped). ``prune``: stop the episodes that can no longer change the
    result (module docstring); False runs every episode to its end. ``reuse``: a candidate
    evaluated before is answered by its earlier episode where the runner is deterministic
    (rig.tuning.memo); False runs an episode for every evaluation.
    """
    executor = executor or InlineExecutor()
    bounded = functools.partial(bounded_episode_fitness, runner, spec.delay_s, log_dir=log_dir)
    # a deterministic runner's repeat of a candidate is its earlier episode (rig.tuning.memo);
    # with a log of every episode wanted, every one runs
    memo = FitnessMemo() if reuse and runner.deterministic and log_dir is None else None

    # the best candidate's episode, run early on a local pool (module docstring): the best
    # after each generation, what ran for which candidate, and the batches so far
    early = isinstance(executor, ProcessPoolExecutor) and runner.deterministic
    best_so_far: list[Candidate] = []
    ahead: list[tuple[Candidate, Future[EpisodeOutcome | None]]] = []
    batches = 0

    def generation_done(t: int, best_f: float, best_x: np.ndarray) -> None:
        best_so_far[:] = [_candidate(best_x)]
        if on_generation is not None:
            on_generation(t, best_f, best_x)

    def run_jobs(jobs: list[Job]) -> list[tuple[float, bool]]:
        nonlocal batches
        if early and batches == spec.generations and best_so_far:  # the last generation's
            # first in the queue: the longest job, beside the generation's short ones
            ahead.append((best_so_far[0], executor.submit(
                final_episode, runner, spec.delay_s, best_so_far[0], best_log)))
        batches += 1
        planned = memo.plan(jobs) if memo is not None else jobs
        # The loosest bounds first (none at all first): those episodes tend to run longest,
        # and a generation waits for its last one, so the short ones are left for its tail
        # (two workers busy 89 % of the wall time instead of 87 %: 3.6-3.8 s against 3.9-4.0
        # s a tuning). Each result goes back to its own candidate: the order changes nothing.
        order = sorted(range(len(planned)), key=lambda i: -_limit(planned[i][1]))
        results: list[tuple[float, bool]] = [(0.0, False)] * len(planned)
        for i, result in zip(order, executor.map(bounded, [planned[i] for i in order]),
                             strict=True):
            results[i] = result
        if memo is None:
            return results
        for (x, _), result in zip(planned, results, strict=True):
            memo.learn(x, result)
        return memo.answers(jobs, ran=len(planned))

    def evaluate_batch(xs: list[np.ndarray]) -> list[float]:
        return [value for value, _ in run_jobs([(_candidate(x), None) for x in xs])]

    def evaluate_bounded(xs: list[np.ndarray], limits: list[float]) -> list[tuple[float, bool]]:
        return run_jobs([(_candidate(x), None if limit == float("inf") else limit)
                         for x, limit in zip(xs, limits, strict=True)])

    started = time.perf_counter()
    try:
        bat = bat_minimize(None, spec.bounds, population=spec.population,
                           generations=spec.generations, loudness=spec.loudness,
                           pulse_rate=spec.pulse_rate, seed=spec.seed,
                           evaluate_batch=None if prune else evaluate_batch,
                           evaluate_bounded=evaluate_bounded if prune else None,
                           on_generation=generation_done)
    except BaseException:  # no best: an early episode's log would name one
        for _, future in ahead:
            if not future.cancel():
                wait([future])
                if best_log is not None:
                    best_log.unlink(missing_ok=True)
        raise
    wall = time.perf_counter() - started
    zeta, wn = float(bat.best_x[0]), float(bat.best_x[1])
    episode, kept = _final_ran_early(ahead, (zeta, wn))
    if not kept:  # for the best as the last generation left it (over any early one's log)
        episode = final_episode(runner, spec.delay_s, (zeta, wn), best_log)
    try:
        controller: ControllerConfig | None = runner_controller(runner, zeta, wn)
    except ConfigError:
        controller = None
    best: dict[str, Any] = episode.as_dict() if episode is not None else {}
    found = episode is not None and not episode.fell
    return TuningResult(found=found, zeta=zeta, wn=wn, fitness=float(bat.best_fitness),
                        gains=controller.gains if controller else (),
                        history=tuple(float(h) for h in bat.history),
                        evaluations=int(bat.evaluations), wall_time_s=wall,
                        best_episode=best, bat=bat, pruned=len(bat.pruned),
                        reused=memo.reused if memo is not None else 0,
                        final_run_early=kept)


def _final_ran_early(ahead: list[tuple[Candidate, Future[EpisodeOutcome | None]]],
                     best: Candidate) -> tuple[EpisodeOutcome | None, bool]:
    """The early final episode's outcome and whether it was for ``best``. Waits for it
    either way: its log is best_log, which a run for another best writes again."""
    if not ahead:
        return None, False
    x, future = ahead[0]
    try:
        outcome = future.result()
    except Exception:  # run again where it can be seen (the same error, if it is for best)
        return None, False
    return outcome, x == best
