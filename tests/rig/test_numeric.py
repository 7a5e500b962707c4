"""rig.numeric against independent references: numpy's inverted-CDF percentile (the
nearest-rank definition) and a known edge."""

from __future__ import annotations

import random

import numpy as np
import pytest

from rig.numeric import bisect_edge, nearest_rank


@pytest.mark.parametrize("n", [1, 2, 7, 100, 1999])
@pytest.mark.parametrize("q", [0.0, 0.5, 0.9, 0.99, 1.0])
def test_nearest_rank_is_numpys_inverted_cdf(n: int, q: float) -> None:
    values = [random.Random(n).uniform(0, 1) for _ in range(n)]
    assert nearest_rank(values, q) == np.percentile(values, q * 100, method="inverted_cdf")


def test_nearest_rank_refuses_nothing_and_bad_q() -> None:
    with pytest.raises(ValueError):
        nearest_rank([], 0.5)
    with pytest.raises(ValueError):
        nearest_rank([1.0], 1.5)


def test_bisection_brackets_a_known_edge_to_the_resolution() -> None:
    calls: list[float] = []

    def holds(x: float) -> bool:
        calls.append(x)
        return x <= 0.0314

    lo, hi = bisect_edge(holds, 0.0, 0.1, 1e-4)
    assert lo <= 0.0314 < hi and hi - lo <= 1e-4
    assert len(calls) == 10  # ceil(log2(0.1 / 1e-4))
    with pytest.raises(ValueError):
        bisect_edge(holds, 0.0, 0.1, 0.0)
