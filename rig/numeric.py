"""Two small numeric rules that several rooms use, written once.

``bisect_edge``: where a predicate stops holding, by bisection (delay margins, delay-error
tolerances, the largest delay held on the rig). ``nearest_rank``: the quantile every latency
and jitter figure of the project reports (p50, p99).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable


def bisect_edge(holds: Callable[[float], bool], lo: float, hi: float, resolution: float
                ) -> tuple[float, float]:
    """Narrow [lo, hi], where ``holds(lo)`` and not ``holds(hi)`` (the caller has checked
    both), to width ``resolution`` or less; returns the final (lo, hi)."""
    if not resolution > 0:
        raise ValueError(f"resolution must be positive, got {resolution!r}")
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return lo, hi


def nearest_rank(values: Iterable[float], q: float) -> float:
    """The nearest-rank quantile of ``values`` (q in [0, 1]): the smallest value with at
    least a fraction ``q`` of the values at or below it. ValueError when empty."""
    ordered = sorted(values)
    if not ordered:
        raise ValueError("no values")
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"q must be in [0, 1], got {q!r}")
    return ordered[max(1, math.ceil(q * len(ordered))) - 1]
