"""rig.tuning.bat: Yang's bat algorithm, checked on known optima and
against a bat-by-bat reference."""

from __future__ import annotations

import inspect
import math
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.tuning.bat import BatResult, bat_minimize

SEEDS = (0, 1, 2, 3)


def sphere(x: np.ndarray) -> float:
    return float(np.sum(x**2))


def rastrigin(x: np.ndarray) -> float:
    return float(10 * x.size + np.sum(x**2 - 10 * np.cos(2 * np.pi * x)))


def _same(a: BatResult, b: BatResult) -> bool:
    return (a.best_x.tobytes() == b.best_x.tobytes() and a.best_fitness == b.best_fitness
            and a.history == b.history and len(a.evaluated) == len(b.evaluated)
            and all(xa.tobytes() == xb.tobytes() and fa == fb
                    for (xa, fa), (xb, fb) in zip(a.evaluated, b.evaluated, strict=True)))


# ---- known optima ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_sphere_2d_reaches_the_origin(seed: int) -> None:
    # paper settings, 100 generations: over 30 seeds the worst was 4.3e-4
    res = bat_minimize(sphere, [(-5.0, 5.0)] * 2, generations=100, seed=seed)
    assert res.best_fitness < 1e-3
    assert np.max(np.abs(res.best_x)) < 0.05


@pytest.mark.parametrize("seed", SEEDS)
def test_rastrigin_2d_finds_the_global_basin(seed: int) -> None:
    # With the paper's loudness 0.5 the local walk (step <= A_mean <= 0.5) cannot jump
    # Rastrigin's unit-spaced basins and most runs stop at a local minimum. Loudness 1 (Yang's
    # A0 = 1) with a slow decay alpha = 0.99 finds the global basin: 100 of 100 seeds within
    # 0.029 of the origin, f < 0.19. The local minima nearest to it are at distance 1, f ~ 1.
    res = bat_minimize(rastrigin, [(-5.12, 5.12)] * 2, population=50, generations=300,
                       loudness=1.0, alpha=0.99, seed=seed)
    assert np.max(np.abs(res.best_x)) < 0.05
    assert res.best_fitness < 0.5


def test_defaults_are_the_papers_table_i_and_yangs_constants() -> None:
    p = inspect.signature(bat_minimize).parameters
    got = {k: p[k].default for k in ("population", "generations", "loudness", "pulse_rate",
                                     "f_min", "f_max", "alpha", "gamma")}
    assert got == {"population": 20, "generations": 20, "loudness": 0.5, "pulse_rate": 0.5,
                   "f_min": 0.0, "f_max": 2.0, "alpha": 0.9, "gamma": 0.9}


# ---- the algorithm itself, bat by bat ------------------------------------------------------


def _reference(fitness: Any, lo: np.ndarray, hi: np.ndarray, n: int, gens: int, A0: float,
               r0: float, fmin: float, fmax: float, alpha: float, gamma: float,
               seed: int) -> tuple[np.ndarray, float, list[float]]:
    """The module docstring's rules written bat by bat (same random-number order)."""
    rng = np.random.default_rng(seed)
    d = lo.size
    x = [lo + (hi - lo) * row for row in rng.random((n, d))]
    v = [np.zeros(d) for _ in range(n)]
    F = [fitness(xi) for xi in x]
    A, r = [A0] * n, [r0] * n
    k = min(range(n), key=lambda i: F[i])
    best, fbest = x[k].copy(), F[k]
    hist = [fbest]
    for t in range(1, gens + 1):
        beta, pulse = rng.random(n), rng.random(n)
        eps = rng.uniform(-1.0, 1.0, (n, d))
        a_mean = sum(A) / n
        cand = []
        for i in range(n):
            f_i = fmin + (fmax - fmin) * beta[i]
            v[i] = v[i] + (x[i] - best) * f_i
            xn = x[i] + v[i]
            if pulse[i] > r[i]:
                xn = best + eps[i] * a_mean
            cand.append(np.minimum(np.maximum(xn, lo), hi))
        Fn = [fitness(c) for c in cand]
        acc = rng.random(n)
        for i in range(n):
            if acc[i] < A[i] and Fn[i] <= F[i]:
                x[i], F[i] = cand[i], Fn[i]
                A[i] *= alpha
                r[i] = r0 * (1 - math.exp(-gamma * t))
            if Fn[i] <= fbest:
                best, fbest = cand[i].copy(), Fn[i]
        hist.append(fbest)
    return best, fbest, hist


@pytest.mark.parametrize("fn", [sphere, rastrigin])
def test_matches_a_bat_by_bat_reference(fn: Any) -> None:
    lo, hi = np.array([-3.0, 0.5]), np.array([2.0, 4.0])
    kw: dict[str, Any] = dict(population=7, generations=15, loudness=0.8, pulse_rate=0.4,
                              f_min=0.1, f_max=1.7, alpha=0.85, gamma=0.7, seed=5)
    res = bat_minimize(fn, list(zip(lo, hi, strict=True)), **kw)
    best, fbest, hist = _reference(fn, lo, hi, 7, 15, 0.8, 0.4, 0.1, 1.7, 0.85, 0.7, 5)
    np.testing.assert_allclose(res.best_x, best, rtol=0, atol=1e-12)
    assert res.best_fitness == pytest.approx(fbest, abs=1e-12)
    np.testing.assert_allclose(res.history, hist, rtol=0, atol=1e-12)


def test_ties_go_to_the_last_bat_as_in_the_sequential_rule() -> None:
    # a flat fitness: every F_new <= F_best, so the best must end on the last candidate
    res = bat_minimize(lambda x: 1.0, [(0.0, 1.0)], population=5, generations=3, seed=2)
    assert res.best_x.tobytes() == res.evaluated[-1][0].tobytes()


# ---- bookkeeping, determinism, bounds, batching ---------------------------------------------


def test_history_counts_and_callback() -> None:
    seen: list[tuple[int, float, np.ndarray]] = []
    res = bat_minimize(sphere, [(-2.0, 2.0)] * 3, population=6, generations=9, seed=3,
                       on_generation=lambda t, f, x: seen.append((t, f, x)))
    assert len(res.history) == 10 and res.evaluations == 60 == len(res.evaluated)
    assert all(b <= a for a, b in zip(res.history, res.history[1:], strict=False))
    assert res.best_fitness == min(f for _, f in res.evaluated) == res.history[-1]
    assert sphere(res.best_x) == res.best_fitness
    assert [t for t, _, _ in seen] == list(range(10))
    assert [f for _, f, _ in seen] == list(res.history)
    assert not res.best_x.flags.writeable


def test_same_seed_is_bit_identical_and_other_seeds_differ() -> None:
    runs = [bat_minimize(rastrigin, [(-5.12, 5.12)] * 2, seed=s) for s in (7, 7, 8, 9)]
    assert _same(runs[0], runs[1])
    first_points = {r.evaluated[0][0].tobytes() for r in runs[1:]}
    assert len(first_points) == 3
    assert not _same(runs[0], runs[2]) and not _same(runs[2], runs[3])


def test_every_evaluated_point_is_inside_the_bounds() -> None:
    # a fitness that pulls to a corner, so flights overshoot and clipping is exercised
    bounds = [(-1.0, 3.0), (10.0, 10.5), (-7.0, -6.0)]
    res = bat_minimize(lambda x: float(x[0] - x[1] + x[2]), bounds, population=15,
                       generations=30, seed=1)
    X = np.array([x for x, _ in res.evaluated])
    lo, hi = np.array(bounds).T
    assert np.all(X >= lo) and np.all(X <= hi)
    assert np.any(X == lo) and np.any(X == hi)  # clipping really happened


def test_batch_and_single_paths_agree_bit_for_bit() -> None:
    calls: list[int] = []

    def batch(xs: list[np.ndarray]) -> list[float]:
        calls.append(len(xs))
        with ThreadPoolExecutor(max_workers=4) as ex:
            return list(ex.map(rastrigin, xs))

    serial = bat_minimize(rastrigin, [(-5.12, 5.12)] * 2, population=12, generations=8, seed=4)
    batched = bat_minimize(None, [(-5.12, 5.12)] * 2, population=12, generations=8, seed=4,
                           evaluate_batch=batch)
    assert _same(serial, batched)
    assert calls == [12] * 9  # one batch per generation, the initial population included


def test_nan_fitness_never_becomes_best() -> None:
    res = bat_minimize(lambda x: math.nan if x[0] > 0 else float(-x[0]), [(-1.0, 1.0)],
                       population=8, generations=5, seed=0)
    assert math.isfinite(res.best_fitness) and res.best_x[0] <= 0


@pytest.mark.parametrize("kwargs", [
    dict(bounds=[]), dict(bounds=[(1.0, 1.0)]), dict(bounds=[(2.0, 1.0)]),
    dict(bounds=[(0.0, math.inf)]), dict(bounds=[(0.0, 1.0, 2.0)]), dict(bounds="ab"),
    dict(population=0), dict(population=2.5), dict(population=True), dict(generations=-1),
    dict(loudness=0.0), dict(loudness=1.5), dict(pulse_rate=-0.1), dict(pulse_rate=math.nan),
    dict(f_min=2.0, f_max=1.0), dict(alpha=0.0), dict(alpha=1.1), dict(gamma=0.0),
    dict(seed=-1), dict(seed=1.5), dict(fitness=None),
])
def test_bad_inputs_raise_config_error(kwargs: dict[str, Any]) -> None:
    args: dict[str, Any] = dict(fitness=sphere, bounds=[(0.0, 1.0)], population=3, generations=2)
    args.update(kwargs)
    with pytest.raises(ConfigError):
        bat_minimize(args.pop("fitness"), args.pop("bounds"), **args)


def test_a_batch_of_the_wrong_length_raises_config_error() -> None:
    with pytest.raises(ConfigError):
        bat_minimize(None, [(0.0, 1.0)], population=3, evaluate_batch=lambda xs: [0.0])


# ---- exact pruning ---------------------------------------------------------------------------


def _pruning(fn: Any, margin: Any) -> Any:
    """A bounded evaluation that prunes every value above its bound, reporting a lower bound
    strictly between the bound and the true value (``margin`` picks where)."""
    calls = {"pruned": 0}

    def evaluate(xs: list[np.ndarray], limits: list[float]) -> list[tuple[float, bool]]:
        out = []
        for x, limit in zip(xs, limits, strict=True):
            value = fn(x)
            if value > limit:
                calls["pruned"] += 1
                low = limit + margin() * (value - limit)
                out.append((low if low > limit else value, True))
            else:
                out.append((value, False))
        return out

    return evaluate, calls


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("fn", [sphere, rastrigin])
def test_pruned_run_is_the_unpruned_run(fn: Any, seed: int) -> None:
    kwargs: dict[str, Any] = dict(population=15, generations=25, seed=seed)
    trace_plain: list[tuple[int, float, bytes]] = []
    trace_pruned: list[tuple[int, float, bytes]] = []
    plain = bat_minimize(fn, [(-5.0, 5.0)] * 2, **kwargs, on_generation=lambda t, f, x:
                         trace_plain.append((t, f, x.tobytes())))
    rng = np.random.default_rng(seed + 100)  # a lower bound anywhere above the bound
    evaluate, calls = _pruning(fn, lambda: float(rng.random()))
    pruned = bat_minimize(None, [(-5.0, 5.0)] * 2, **kwargs, evaluate_bounded=evaluate,
                          on_generation=lambda t, f, x: trace_pruned.append((t, f, x.tobytes())))
    assert calls["pruned"] > 0 and len(pruned.pruned) == calls["pruned"]
    assert trace_pruned == trace_plain
    assert (pruned.best_x.tobytes(), pruned.best_fitness, pruned.history) == \
        (plain.best_x.tobytes(), plain.best_fitness, plain.history)
    # every candidate of every generation is where the unpruned run put it (so every velocity,
    # acceptance, loudness and pulse rate was the same); values differ only where pruned,
    # and there they are lower bounds
    cut = set(pruned.pruned)
    for i, ((xa, fa), (xb, fb)) in enumerate(zip(pruned.evaluated, plain.evaluated,
                                                  strict=True)):
        assert xa.tobytes() == xb.tobytes()
        assert (fa < fb) if i in cut else (fa == fb)
    assert min(cut) >= 15  # the initial population is never pruned


def test_pruning_with_the_tightest_lower_bound_is_still_the_unpruned_run() -> None:
    evaluate, calls = _pruning(sphere, lambda: 1e-300)  # barely above the bound
    pruned = bat_minimize(None, [(-5.0, 5.0)] * 2, seed=7, evaluate_bounded=evaluate)
    plain = bat_minimize(sphere, [(-5.0, 5.0)] * 2, seed=7)
    assert calls["pruned"] > 0
    assert (pruned.best_x.tobytes(), pruned.best_fitness, pruned.history) == \
        (plain.best_x.tobytes(), plain.best_fitness, plain.history)
    assert [x.tobytes() for x, _ in pruned.evaluated] == [x.tobytes() for x, _ in plain.evaluated]


def test_a_pruned_value_not_above_its_bound_raises_config_error() -> None:
    def liar(xs: list[np.ndarray], limits: list[float]) -> list[tuple[float, bool]]:
        return [(min(limit, 0.0), True) for limit in limits]

    with pytest.raises(ConfigError, match="bound"):
        bat_minimize(None, [(-1.0, 1.0)], population=3, generations=1, evaluate_bounded=liar)
