"""Shared timing helpers for the benchmark scripts: best of N wall-clock runs, alone or in
interleaved rounds."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_of(fn: Callable[[], object], repeats: int = 5) -> float:
    """Minimum wall time of ``repeats`` calls, s (the least disturbed run on a shared core)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def best_of_rounds(fns: dict[str, Callable[[], object]], rounds: int = 7) -> dict[str, float]:
    """Minimum wall time of each of ``fns`` over ``rounds`` rounds, each round calling every
    one once, s. A machine whose load drifts (another process, a shared core) slows all of
    them in the same rounds, so their ratios stay put where one after another they did not
    (a bare loop measured 35-51 ms in three script runs)."""
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(rounds):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def table(rows: list[tuple[str, float, str]], baseline: float, unit: str = "us/step") -> None:
    """Print rows (name, value, note) with each value as a ratio to ``baseline``."""
    print(f"{'':44s} {unit:>12s} {'ratio':>8s}")
    for name, value, note in rows:
        print(f"{name:44s} {value:12.2f} {value / baseline:7.2f}x  {note}")
