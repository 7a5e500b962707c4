"""Independent reference for the plant: equations derived here from the Lagrangian by sympy.

Nothing is shared with the FMU's C code: kinetic and potential energy are written from the
geometry (docs/PHYSICS.md's coordinates), Lagrange's equations are formed symbolically, friction
enters through a Rayleigh dissipation function, and scipy's ``solve_ivp`` integrates the
result. Dynamics follow python-control's ``f(t, x, u, params)`` convention.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from rig.plant_params import PlantParams

_NAMES = ("Mc", "m1", "m2", "L1", "L2", "l1", "l2", "J1", "J2", "f", "b1", "b2", "g")


@cache
def _derived() -> tuple[Callable[..., np.ndarray], Callable[..., float]]:
    t = sp.symbols("t")
    Mc, m1, m2, L1, L2, l1, l2, J1, J2, f, b1, b2, g, F = sp.symbols(
        "Mc m1 m2 L1 L2 l1 l2 J1 J2 f b1 b2 g F")
    x, th1, th2 = (sp.Function(n)(t) for n in ("x", "th1", "th2"))
    # centres of mass; angles from the upward vertical, positive towards +x
    c1 = sp.Matrix([x + l1 * sp.sin(th1), l1 * sp.cos(th1)])
    c2 = sp.Matrix([x + L1 * sp.sin(th1) + l2 * sp.sin(th2),
                    L1 * sp.cos(th1) + l2 * sp.cos(th2)])
    v1, v2 = c1.diff(t), c2.diff(t)
    T = (Mc * x.diff(t) ** 2 + m1 * v1.dot(v1) + m2 * v2.dot(v2)
         + J1 * th1.diff(t) ** 2 + J2 * th2.diff(t) ** 2) / 2
    U = g * (m1 * c1[1] + m2 * c2[1])
    R = (f * x.diff(t) ** 2 + b1 * th1.diff(t) ** 2 + b2 * (th2.diff(t) - th1.diff(t)) ** 2) / 2
    L = T - U
    q = [x, th1, th2]
    forces = [F, 0, 0]
    eqs = [sp.diff(L.diff(qi.diff(t)), t) - L.diff(qi) + R.diff(qi.diff(t)) - Qi
           for qi, Qi in zip(q, forces, strict=True)]
    acc = [qi.diff(t, 2) for qi in q]
    M, rhs = sp.linear_eq_to_matrix([sp.expand(e) for e in eqs], acc)
    qs = sp.symbols("q0:3")
    ws = sp.symbols("w0:3")
    subs = {qi.diff(t): w for qi, w in zip(q, ws, strict=True)}
    subs.update({qi: s for qi, s in zip(q, qs, strict=True)})
    M = M.subs(subs)
    rhs = rhs.subs(subs)
    T_num = T.subs(subs)
    params = (Mc, m1, m2, L1, L2, l1, l2, J1, J2, f, b1, b2, g)
    mass_rhs = sp.lambdify((*qs, *ws, F, *params), (M, rhs), "numpy")
    energy = sp.lambdify((*qs, *ws, *params), T_num + U.subs(subs), "numpy")
    return mass_rhs, energy


def _pvals(p: PlantParams) -> list[float]:
    return [getattr(p, n) for n in _NAMES]


def dynamics(t: float, x: np.ndarray, u: float, params: PlantParams) -> np.ndarray:
    """x' for state [x, theta1, theta2, dx, dtheta1, dtheta2] and force u (N)."""
    mass_rhs, _ = _derived()
    M, rhs = mass_rhs(*x, u, *_pvals(params))
    acc = np.linalg.solve(np.asarray(M, float), np.asarray(rhs, float).ravel())
    return np.concatenate([x[3:], acc])


def energy(x: np.ndarray, params: PlantParams) -> float:
    """Total mechanical energy, J, with zero potential at the pivot height."""
    _, e = _derived()
    return float(e(*x, *_pvals(params)))


def simulate(x0: np.ndarray, params: PlantParams, force: Callable[[float], float] | None,
             step_s: float, n_steps: int) -> np.ndarray:
    """States at k * step_s, k = 0..n_steps, with the force held over each step (ZOH).

    Tight tolerances: DOP853 with rtol = atol = 1e-12. With a force the integration restarts
    at every step so the held force matches what the co-simulation master gives the FMU;
    without one (free motion) it runs in one piece.
    """
    if force is None:
        times = np.arange(n_steps + 1) * step_s
        sol = solve_ivp(dynamics, (0.0, times[-1]), np.asarray(x0, float), method="DOP853",
                        args=(0.0, params), rtol=1e-12, atol=1e-12, t_eval=times)
        return sol.y.T
    out = np.empty((n_steps + 1, 6))
    out[0] = x = np.asarray(x0, float)
    for k in range(n_steps):
        u = force(k * step_s)
        sol = solve_ivp(dynamics, (k * step_s, (k + 1) * step_s), x, method="DOP853",
                        args=(u, params), rtol=1e-12, atol=1e-12)
        out[k + 1] = x = sol.y[:, -1]
    return out
