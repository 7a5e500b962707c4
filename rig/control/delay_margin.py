"""What a transport delay does to a sampled state-feedback loop: exact discrete analysis.

The controller samples x at t_n = n Ts and its command reaches the plant ``delay`` seconds
later, where it is held until the next command arrives (zero-order hold). Writing
delay = k Ts + r (0 <= r < Ts), the plant sees u[n-k-1] for the first r of each period and
u[n-k] for the rest, so
    x[n+1] = Phi x[n] + G_late u[n-k-1] + G_early u[n-k],
    G_early = int_0^{Ts-r} e^{A s} ds B,   G_late = e^{A (Ts-r)} int_0^r e^{A s} ds B.
Stacking the k+1 commands in flight gives a finite linear system whose spectral radius says
whether the loop is stable. No Pade approximation anywhere.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from rig.control.linear_model import LinearModel
from rig.errors import ConfigError
from rig.numeric import bisect_edge

Matrix = NDArray[np.float64]


def zoh_parts(A: Matrix, B: Matrix, t: float) -> tuple[Matrix, Matrix]:
    """(e^{A t}, int_0^t e^{A s} ds B) for t >= 0 s, from one augmented matrix exponential."""
    n, m = A.shape[0], B.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n] = A
    big[:n, n:] = B
    e = expm(big * t)
    return e[:n, :n], e[:n, n:]


def split_delay(delay_s: float, period_s: float) -> tuple[int, float]:
    """delay = k period + r with 0 <= r < period (s); an exact multiple gives r = 0."""
    if not (period_s > 0 and delay_s >= 0):
        raise ConfigError(f"need a positive control period and a non-negative delay, got "
                          f"{period_s!r} s and {delay_s!r} s")
    k = int(delay_s // period_s)
    r = delay_s - k * period_s
    if np.isclose(r, period_s, rtol=0.0, atol=1e-12):
        k, r = k + 1, 0.0
    return k, max(r, 0.0)


def loop_matrix(model: LinearModel, period_s: float, delay_s: float, u_row: Matrix,
                stored: int) -> Matrix:
    """One-period transition of z[n] = [x[n], u[n-1], ..., u[n-m]] for any linear control law.

    ``u_row`` (1 x (n + stored)) gives u[n] over [x[n], u[n-1], ..., u[n-stored]]; the plant
    sees the command ``delay_s`` late (module docstring). m = max(stored, k + 1).
    """
    A, B = model.A, model.B
    n = A.shape[0]
    k, r = split_delay(delay_s, period_s)
    m = max(stored, k + 1)
    phi, _ = zoh_parts(A, B, period_s)
    phi_early, g_early = zoh_parts(A, B, period_s - r)
    _, g_r = zoh_parts(A, B, r)
    g_late = phi_early @ g_r
    u_now = np.zeros((1, n + m))
    u_now[:, :n + stored] = u_row

    def past(j: int) -> Matrix:  # u[n-j] as a row over z[n]
        if j == 0:
            return u_now
        row = np.zeros((1, n + m))
        row[0, n + j - 1] = 1.0
        return row

    M = np.zeros((n + m, n + m))
    M[:n, :n] = phi
    M[:n] += g_early @ past(k) + g_late @ past(k + 1)
    M[n] = u_now[0]  # shift register: u[n] enters first
    for j in range(1, m):
        M[n + j, n + j - 1] = 1.0
    return M


def closed_loop_matrix(model: LinearModel, K: Matrix, period_s: float, delay_s: float) -> Matrix:
    """One-period transition of [x; commands in flight] under u[n] = -K x[n] and the delay."""
    return loop_matrix(model, period_s, delay_s, -np.atleast_2d(K), 0)


def spectral_radius(model: LinearModel, K: Matrix, period_s: float, delay_s: float) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(model, K, period_s,
                                                                     delay_s)))))


def delay_margin(model: LinearModel, K: Matrix, period_s: float, *, max_delay_s: float = 0.5,
                 resolution_s: float = 1e-5) -> float:
    """The smallest delay (s) at which the sampled loop stops being stable.

    0.0 if it is unstable without delay; ``max_delay_s`` if it stays stable up to there.
    Scans in steps of a twentieth of the period, then bisects to ``resolution_s``.
    """
    def stable(d: float) -> bool:
        return spectral_radius(model, K, period_s, d) < 1.0

    if not stable(0.0):
        return 0.0
    step = period_s / 20
    lo = 0.0
    while lo + step <= max_delay_s:
        hi = lo + step
        if not stable(hi):
            return bisect_edge(stable, lo, hi, resolution_s)[1]
        lo = hi
    return max_delay_s
