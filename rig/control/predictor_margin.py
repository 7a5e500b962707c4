"""How the predictor controller (:mod:`rig.control.predictor`) fares when the delay it assumes
is not the loop's: exact discrete analysis, as :mod:`rig.control.delay_margin` does for the
static controller.

The loop carries x[n] and the commands in flight. The plant sees the TRUE delay
D = k Ts + r (x[n+1] = Phi x[n] + G_early u[n-k] + G_late u[n-k-1]); the controller predicts
over its ASSUMED delay D' (u[n] = -K (e^{A D'} x[n] + sum_j H'_j u[n-j])). With D' = D the
prediction is exact and the loop's eigenvalues are the delay-free sampled loop's plus zeros;
with D' != D the error is amplified by the unstable plant over the delay.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rig.control.delay_margin import loop_matrix
from rig.control.linear_model import LinearModel
from rig.control.predictor import prediction
from rig.numeric import bisect_edge

Matrix = NDArray[np.float64]


def predictor_loop_matrix(model: LinearModel, K: Matrix, period_s: float, true_delay_s: float,
                          assumed_delay_s: float) -> Matrix:
    """One-period transition of z[n] = [x[n], u[n-1], ..., u[n-m]] (m stored commands)."""
    K = np.atleast_2d(np.asarray(K, dtype=np.float64))
    pred = prediction(model, period_s, assumed_delay_s)
    u_row = np.hstack([-K @ pred.phi, -K @ pred.H])  # u[n] = -K (phi x[n] + H u_past)
    return loop_matrix(model, period_s, true_delay_s, u_row, pred.depth)


def predictor_spectral_radius(model: LinearModel, K: Matrix, period_s: float,
                              true_delay_s: float, assumed_delay_s: float) -> float:
    M = predictor_loop_matrix(model, K, period_s, true_delay_s, assumed_delay_s)
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def mismatch_tolerance(model: LinearModel, K: Matrix, period_s: float, true_delay_s: float,
                       *, resolution: float = 1e-4, widest: float = 0.5) -> tuple[float, float]:
    """(under, over): the largest relative errors of the assumed delay, below and above the
    true one, at which the loop stays stable (fractions; ``widest`` if it never fails there).
    """
    def stable(rel: float) -> bool:
        assumed = true_delay_s * (1.0 + rel)
        return predictor_spectral_radius(model, K, period_s, true_delay_s, assumed) < 1.0

    def edge(sign: float) -> float:
        if stable(sign * widest):
            return widest
        return bisect_edge(lambda rel: stable(sign * rel), 0.0, widest, resolution)[0]

    if not stable(0.0):
        return 0.0, 0.0
    return edge(-1.0), edge(1.0)
