"""The bat algorithm of Yang (2010), "A New Metaheuristic Bat-Inspired Algorithm", minimizing.

Per generation t = 1, 2, ... and bat i (position x_i, velocity v_i, loudness A_i, pulse rate r_i):
    f_i = f_min + (f_max - f_min) beta,    beta ~ U[0, 1]                   (Yang eq. 2)
    v_i <- v_i + (x_i - x_best) f_i                                         (eq. 3)
    x_new = x_i + v_i                                                       (eq. 4)
    if rand > r_i: x_new = x_best + eps A_mean, eps ~ U[-1, 1] per dimension (eq. 5)
    x_new clipped to the bounds
    if rand < A_i and F(x_new) <= F_i: x_i <- x_new, F_i <- F(x_new),
                                       A_i <- alpha A_i, r_i <- r0 (1 - exp(-gamma t))  (eq. 6)
    if F(x_new) <= F_best: x_best <- x_new
F is the fitness, F_i the fitness of bat i's current position. Acceptance compares the new
solution with the bat's OWN current fitness, as Yang's reference MATLAB code does (his pseudocode
writes "f(x_i) < f(x*)", which that code reads as F_new <= F_i); the best is updated from every
new solution, accepted or not, so it never gets worse. The velocity is kept whether or not x_new
is accepted (also as in the reference code).

Batching: Yang's pseudocode ranks the bats and finds the current best once per iteration, at its
end, so every bat of generation t flies relative to the best found up to generation t - 1. That
makes a generation's positions independent of its own fitness values: all of them are generated
first, evaluated together (one ``evaluate_batch`` call, which may run them concurrently), then
accepted or rejected in bat order. (Yang's demo code updates the best inside the per-bat loop
instead; that sequential variant cannot be batched and is not what is implemented.)

Initial state: positions uniform in the bounds, velocities zero, A_i = loudness, r_i = pulse_rate
(= r0). Eq. 6 then sets r_i = r0 (1 - exp(-gamma t)) on each acceptance, which is below r0 in
early generations and tends to r0: the formula as published. A_mean is the mean loudness at the
start of the generation. Random numbers come from one ``numpy.random.Generator`` in a fixed order
(all of a generation's draws are made whatever the outcomes), so a seed fixes the run bit for bit.

With f >= 0 eq. 3 pushes a bat AWAY from the best (for a fixed best, e_{t+1} = (2 + f) e_t -
e_{t-1} with e = x_i - x_best grows): the flights explore outwards, often to the bounds, and the
refinement comes from the local walk, whose step (at most the mean loudness) shrinks as bats
accept. That is the algorithm as published. Yang's MATLAB demo draws f = f_min + (f_min - f_max)
beta, i.e. f in [-2, 0], which makes the flights attractive; f_min = -2, f_max = 0 reproduces it.
Either way it is a weak global optimizer on multimodal functions (see tests/test_bat.py).

Defaults are the paper's Table I (population 20, generations 20, loudness 0.5, pulse rate 0.5);
the paper gives no frequency range or decay constants, so f_min = 0, f_max = 2 and
alpha = gamma = 0.9, Yang's own example values, stand in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rig.errors import ConfigError

Vector = NDArray[np.float64]
Fitness = Callable[[np.ndarray], float]
BatchFitness = Callable[[list[np.ndarray]], list[float]]
GenerationHook = Callable[[int, float, np.ndarray], None]
# positions and per-position bounds -> per position (value, pruned); see bat_minimize
BoundedBatchFitness = Callable[[list[np.ndarray], list[float]], list[tuple[float, bool]]]


@dataclass(frozen=True, eq=False)
class BatResult:
    """Outcome of one run. Arrays are read-only copies.

    history[t] is the best fitness after generation t (0 = the initial population), so it has
    generations + 1 entries and never increases. ``evaluated`` holds every (x, F(x)) pair in
    evaluation order; ``evaluations`` is its length, population * (generations + 1).
    ``pruned`` holds the indices into ``evaluated`` of the evaluations that were stopped early
    (``evaluate_bounded``): their value there is a lower bound of F(x), not F(x) itself.
    """

    best_x: Vector
    best_fitness: float
    history: tuple[float, ...]
    evaluations: int
    evaluated: tuple[tuple[Vector, float], ...]
    pruned: tuple[int, ...] = ()


def _frozen(x: np.ndarray) -> Vector:
    out = np.array(x, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


def _check_bounds(bounds: Sequence[tuple[float, float]]) -> tuple[Vector, Vector]:
    try:
        arr = np.asarray(bounds, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bounds must be a sequence of (low, high) pairs, got {bounds!r}") \
            from exc
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] != 2:
        raise ConfigError(f"bounds must be a non-empty sequence of (low, high) pairs, "
                          f"got shape {arr.shape}")
    lo, hi = arr[:, 0].copy(), arr[:, 1].copy()
    if not (np.all(np.isfinite(arr)) and np.all(lo < hi)):
        raise ConfigError(f"every bound needs finite low < high, got {bounds!r}")
    return lo, hi


def _check_count(name: str, value: int, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_settings(loudness: float, pulse_rate: float, f_min: float, f_max: float,
                    alpha: float, gamma: float) -> None:
    values = {"loudness": loudness, "pulse_rate": pulse_rate, "f_min": f_min, "f_max": f_max,
              "alpha": alpha, "gamma": gamma}
    for name, v in values.items():
        if not math.isfinite(v):
            raise ConfigError(f"{name} must be finite, got {v!r}")
    if not 0 < loudness <= 1:
        raise ConfigError(f"loudness must be in (0, 1] (it is compared with U[0, 1]), "
                          f"got {loudness}")
    if not 0 <= pulse_rate <= 1:
        raise ConfigError(f"pulse_rate must be in [0, 1], got {pulse_rate}")
    if f_min > f_max:
        raise ConfigError(f"f_min must not exceed f_max, got {f_min} > {f_max}")
    if not 0 < alpha <= 1:
        raise ConfigError(f"alpha must be in (0, 1], got {alpha}")
    if gamma <= 0:
        raise ConfigError(f"gamma must be positive, got {gamma}")


def _evaluator(fitness: Fitness | None,
               evaluate_batch: BatchFitness | None) -> Callable[[Vector], Vector]:
    """Wraps the user's evaluation: one call per generation, NaN read as +inf (never best)."""
    if evaluate_batch is None:
        if fitness is None:
            raise ConfigError("give a fitness function or an evaluate_batch function")
        single = fitness

        def evaluate_batch(xs: list[np.ndarray]) -> list[float]:
            return [single(x) for x in xs]

    batch = evaluate_batch

    def run(positions: Vector) -> Vector:
        xs = [_frozen(x) for x in positions]  # read-only: a fitness cannot alter the swarm
        values = np.array([float(v) for v in batch(xs)], dtype=np.float64)
        if values.shape != (len(xs),):
            raise ConfigError(f"evaluate_batch returned {values.size} values for "
                              f"{len(xs)} positions")
        values[np.isnan(values)] = np.inf
        return values

    return run


def _bounded_evaluator(evaluate_bounded: BoundedBatchFitness
                       ) -> Callable[[Vector, Vector], tuple[Vector, NDArray[np.bool_]]]:
    """Wraps a bounded batch evaluation: checks its promise, NaN read as +inf."""

    def run(positions: Vector, limits: Vector) -> tuple[Vector, NDArray[np.bool_]]:
        xs = [_frozen(x) for x in positions]
        out = list(evaluate_bounded(xs, [float(b) for b in limits]))
        if len(out) != len(xs):
            raise ConfigError(f"evaluate_bounded returned {len(out)} values for "
                              f"{len(xs)} positions")
        values = np.array([float(v) for v, _ in out], dtype=np.float64)
        pruned = np.array([bool(p) for _, p in out], dtype=bool)
        values[np.isnan(values)] = np.inf
        if np.any(pruned & ~(values > limits)):
            raise ConfigError("evaluate_bounded pruned an evaluation without a value above "
                              "its bound")
        return values, pruned

    return run


def bat_minimize(fitness: Fitness | None, bounds: Sequence[tuple[float, float]], *,
                 population: int = 20, generations: int = 20, loudness: float = 0.5,
                 pulse_rate: float = 0.5, f_min: float = 0.0, f_max: float = 2.0,
                 alpha: float = 0.9, gamma: float = 0.9, seed: int = 0,
                 evaluate_batch: BatchFitness | None = None,
                 evaluate_bounded: BoundedBatchFitness | None = None,
                 on_generation: GenerationHook | None = None) -> BatResult:
    """Minimize ``fitness`` over the box ``bounds`` with Yang's bat algorithm (module docstring).

    ``evaluate_batch`` replaces ``fitness`` when given: it receives one generation's positions
    (read-only arrays, in bat order) and must return their fitness values in the same order.
    ``on_generation(t, best_fitness, best_x)`` is called after generation t = 0 .. generations.

    ``evaluate_bounded`` replaces both, and allows exact pruning: it receives the positions and
    one bound per position, and returns per position ``(value, pruned)``: ``(F(x), False)``,
    or ``(lower, True)`` with F(x) >= lower > bound (the evaluation was stopped once it could
    only end above its bound). The bound is what the run's decisions need to know: a new
    solution of bat i changes something only if F_new <= F_best (the global best) or if it is
    accepted, i.e. rand_i < A_i (drawn before the batch: the stream is the same) and
    F_new <= F_i. So bound_i = max(F_best, F_i if rand_i < A_i else -inf), and a value above
    it changes no acceptance, no best and no history: the run is bit for bit the run without
    pruning, except that ``evaluated`` holds the lower bounds of the ``pruned`` evaluations.
    The initial population is never pruned (its values become the bats' F_i).
    Raises ConfigError for invalid settings.
    """
    lo, hi = _check_bounds(bounds)
    _check_count("population", population, 1)
    _check_count("generations", generations, 0)
    _check_settings(loudness, pulse_rate, f_min, f_max, alpha, gamma)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    bounded = _bounded_evaluator(evaluate_bounded) if evaluate_bounded is not None else None
    evaluate = (_evaluator(fitness, evaluate_batch) if bounded is None else
                lambda xs: bounded(xs, np.full(len(xs), np.inf))[0])
    rng = np.random.default_rng(int(seed))
    n, dim = int(population), lo.size
    evaluated: list[tuple[Vector, float]] = []
    pruned: list[int] = []

    def record(positions: Vector, values: Vector) -> None:
        evaluated.extend((_frozen(x), float(v)) for x, v in zip(positions, values, strict=True))

    x = lo + (hi - lo) * rng.random((n, dim))
    v = np.zeros((n, dim))
    fit = evaluate(x)
    record(x, fit)
    A = np.full(n, float(loudness))
    r = np.full(n, float(pulse_rate))
    i_best = int(np.argmin(fit))
    best_x, best_f = x[i_best].copy(), float(fit[i_best])
    history = [best_f]
    if on_generation is not None:
        on_generation(0, best_f, _frozen(best_x))

    for t in range(1, int(generations) + 1):
        # 1. every bat's candidate, relative to the best of the previous generation
        freq = f_min + (f_max - f_min) * rng.random(n)
        v = v + (x - best_x) * freq[:, None]
        cand = x + v
        walk = rng.random(n) > r
        eps = rng.uniform(-1.0, 1.0, (n, dim))
        cand[walk] = best_x + eps[walk] * A.mean()
        np.clip(cand, lo, hi, out=cand)
        # the acceptance draws, made here (nothing is drawn in between: the same stream)
        loud = rng.random(n) < A
        # 2. one batch
        if bounded is None:
            new_fit = evaluate(cand)
        else:
            limits = np.maximum(best_f, np.where(loud, fit, -np.inf))
            new_fit, cut = bounded(cand, limits)
            pruned.extend(len(evaluated) + int(i) for i in np.flatnonzero(cut))
        record(cand, new_fit)
        # 3. acceptance (per bat, independent of the other bats' outcomes)
        accept = loud & (new_fit <= fit)
        x[accept], fit[accept] = cand[accept], new_fit[accept]
        A[accept] *= alpha
        r[accept] = pulse_rate * (1.0 - math.exp(-gamma * t))
        # the bat-by-bat rule "best <- x_new if F_new <= F_best" ends on the LAST minimum
        i_min = n - 1 - int(np.argmin(new_fit[::-1]))
        if new_fit[i_min] <= best_f:
            best_x, best_f = cand[i_min].copy(), float(new_fit[i_min])
        history.append(best_f)
        if on_generation is not None:
            on_generation(t, best_f, _frozen(best_x))

    return BatResult(best_x=_frozen(best_x), best_fitness=best_f, history=tuple(history),
                     evaluations=len(evaluated), evaluated=tuple(evaluated),
                     pruned=tuple(pruned))
