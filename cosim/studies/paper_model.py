"""The paper's own tuning set-up: the linear model plus a first-order Pade state for the delay.

Two variants of the 7th state x7, for the comparison table:

* ``"printed"``, eq. 18-19 as printed: x7' = +(2/Gamma) x7 - (4/Gamma) x1. The pole +2/Gamma is
  unstable, and x7 feeds nothing: the plant sees u = -K x undelayed, so the plant states do not
  depend on Gamma at all and the "delay" is not in the loop. (Eq. 18 writes theta1 where the
  matrix of eq. 19 has x1; either way it feeds nothing. The matrix is followed.)
* ``"corrected"``: the first-order Pade e^{-s Gamma} ~ (1 - s Gamma/2) / (1 + s Gamma/2) on the
  command path, which is where a transport delay on the command sits:
      x7' = -(2/Gamma) x7 + (4/Gamma) u_c,   u_d = x7 - u_c,   u_c = -K x,   x' = A x + B u_d.
  x7 = 0 at t = 0: the filter is at rest, as a delay line that carried no command before the
  start. (The Pade then passes -u_c at once, its non-minimum-phase jump, where a true delay would
  pass nothing for Gamma seconds: one more way the approximation differs.)

The paper's fitness, as reproduced here: from a 3 degree tilt of both links, the integral of the
squared error of the six plant states, J = sum_i int_0^T x_i^2 dt (SI units: m, rad, m/s,
rad/s mixed, unweighted, as "square of error" suggests), on the linear closed loop. The
simulation is exact: x(n dt) = e^{A_cl n dt} x0 and the integral over each step is x' W x with
W = int_0^dt e^{A_cl' s} P e^{A_cl s} ds (Van Loan; P selects the plant states), so ``dt`` only
sets how often divergence is checked. In the printed variant x7 (which grows as e^{2t/Gamma})
is left out of the simulation: it acts on nothing, so that fitness does not depend on Gamma.
A loop whose state norm passes DIVERGED_NORM counts as diverged and scores
DIVERGED_NORM^2 (3 T - t_div): above any loop that stays below DIVERGED_NORM (those score under
about DIVERGED_NORM^2 T), and the later the divergence the lower the score. A (zeta, wn) that
the pole placement refuses (dominant pair on a pendulum pole) scores as diverged at t = 0.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from rig.control.design import ZETA_WN_BOUNDS, Gains, place_gains
from rig.control.linear_model import LinearModel
from rig.errors import ConfigError
from rig.tuning.bat import BatResult, bat_minimize

Matrix = NDArray[np.float64]
Variant = Literal["printed", "corrected"]
VARIANTS: tuple[Variant, ...] = ("printed", "corrected")

N_PLANT = 6
TILT_RAD = math.radians(3.0)
DEFAULT_X0 = (0.0, TILT_RAD, TILT_RAD, 0.0, 0.0, 0.0)  # both links 3 degrees (theta2 absolute)
DIVERGED_NORM = 100.0  # state norm (SI) beyond which the linear loop counts as diverged
DEFAULT_DT = 0.01  # s, divergence check interval (the integration itself is exact)
# Bounds for (zeta, wn): the paper does not give them. zeta in [0.01, 1]: an underdamped to
# critically damped dominant pair, as the paper's two variables suggest (zeta = 0 would be
# marginal); wn in [0.1, 5] rad/s: brackets all of Table II (0.46-1.13) with room either side,
# and ends near the mirrored pendulum poles (4.10, 5.13 rad/s) so the pair stays the slow one.
# For the delay-free loop the fitness optimum lies on the zeta = 1 edge (wn ~ 1.6-1.7 rad/s);
# beyond it (zeta ~ 1.2-1.5) the fitness is only about 1 % lower.
PAPER_BOUNDS = ZETA_WN_BOUNDS


class PadeFilter(NamedTuple):
    """First-order state space of one Pade state: x7' = a x7 + b y, y_d = c x7 + d y (1/s)."""

    a: float
    b: float
    c: float
    d: float

    def frequency_response(self, omega: NDArray[np.float64]) -> NDArray[np.complex128]:
        """y_d / y at s = j omega (omega in rad/s)."""
        s = 1j * np.asarray(omega, dtype=np.float64)
        return np.asarray(self.c * self.b / (s - self.a) + self.d, dtype=np.complex128)


def _check_delay(delay_s: float) -> float:
    if not (math.isfinite(delay_s) and delay_s > 0):
        raise ConfigError(f"the Pade model needs a positive finite delay, got {delay_s!r} s")
    return float(delay_s)


def _check_variant(variant: str) -> Variant:
    if variant not in VARIANTS:
        raise ConfigError(f"variant must be one of {VARIANTS}, got {variant!r}")
    return variant


def pade_filter(delay_s: float, variant: Variant) -> PadeFilter:
    """The Pade state's coefficients. For "printed" c = d = 0: its output goes nowhere."""
    g = _check_delay(delay_s)
    if _check_variant(variant) == "printed":
        return PadeFilter(a=2.0 / g, b=-4.0 / g, c=0.0, d=0.0)
    return PadeFilter(a=-2.0 / g, b=4.0 / g, c=1.0, d=-1.0)


class PadeLoop(NamedTuple):
    """The 7-state closed loop [x; x7]' = A_cl [x; x7] under u_c = -K x."""

    A_cl: Matrix
    variant: Variant
    delay_s: float

    @property
    def pade_feeds_plant(self) -> bool:
        return bool(np.any(self.A_cl[:N_PLANT, N_PLANT:] != 0.0))

    def poles(self) -> NDArray[np.complex128]:
        """All seven closed-loop poles (rad/s), the printed variant's +2/Gamma included."""
        return np.asarray(np.linalg.eigvals(self.A_cl), dtype=np.complex128)

    def plant_poles(self) -> NDArray[np.complex128]:
        """The poles that move the plant states (rad/s): all of them unless x7 feeds nothing."""
        if self.pade_feeds_plant:
            return self.poles()
        return np.asarray(np.linalg.eigvals(self.A_cl[:N_PLANT, :N_PLANT]), dtype=np.complex128)

    def plant_stable(self) -> bool:
        """What a model-based check of the six plant states reports: stable or not."""
        return bool(np.all(self.plant_poles().real < 0))


def pade_closed_loop(model: LinearModel, K: Matrix, delay_s: float,
                     variant: Variant) -> PadeLoop:
    """A_cl of the plant, u_c = -K x (K: 1x6, N per SI state unit) and the Pade state."""
    pf = pade_filter(delay_s, variant)
    K = np.atleast_2d(np.asarray(K, dtype=np.float64))
    if K.shape != (1, N_PLANT) or model.A.shape != (N_PLANT, N_PLANT):
        raise ConfigError(f"expected a 6-state plant and a 1x6 gain, got A {model.A.shape}, "
                          f"K {K.shape}")
    A, B = model.A, model.B
    A_cl = np.zeros((N_PLANT + 1, N_PLANT + 1))
    if variant == "printed":
        A_cl[:N_PLANT, :N_PLANT] = A - B @ K
        A_cl[N_PLANT, 0] = pf.b  # driven by x1, eq. 19
    else:
        # u_d = c x7 + d u_c with u_c = -K x
        A_cl[:N_PLANT, :N_PLANT] = A - pf.d * (B @ K)
        A_cl[:N_PLANT, N_PLANT:] = pf.c * B
        A_cl[N_PLANT, :N_PLANT] = -pf.b * K[0]
    A_cl[N_PLANT, N_PLANT] = pf.a
    return PadeLoop(A_cl=A_cl, variant=variant, delay_s=float(delay_s))


def _step_matrices(A: Matrix, dt: float, weights: NDArray[np.float64]) -> tuple[Matrix, Matrix]:
    """(e^{A dt}, int_0^dt e^{A' s} diag(weights) e^{A s} ds) by Van Loan's block exponential."""
    n = A.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = -A.T
    big[:n, n:] = np.diag(weights)
    big[n:, n:] = A
    e = expm(big * dt)
    phi = e[n:, n:]
    W = phi.T @ e[:n, n:]
    return phi, 0.5 * (W + W.T)


def penalty(t_diverged_s: float, duration_s: float) -> float:
    """Score of a loop that diverged at t_diverged_s (s): DIVERGED_NORM^2 (3 T - t_div).

    At least 2 DIVERGED_NORM^2 T, twice what a loop that stays below DIVERGED_NORM can score.
    """
    return DIVERGED_NORM**2 * (3.0 * duration_s - t_diverged_s)


def squared_error(A_cl: Matrix, x0: NDArray[np.float64], duration_s: float, dt: float,
                  observed: int = N_PLANT) -> float:
    """sum over the first ``observed`` states of int_0^T x_i^2 dt (T, dt in s), or the penalty.

    x' = A_cl x from x0; divergence (norm of the observed states above DIVERGED_NORM) is
    checked every dt.
    """
    steps = round(duration_s / dt)
    if steps < 1 or not math.isclose(steps * dt, duration_s, rel_tol=1e-9):
        raise ConfigError(f"duration {duration_s} s must be a positive multiple of dt {dt} s")
    weights = np.zeros(A_cl.shape[0])
    weights[:observed] = 1.0
    phi, W = _step_matrices(A_cl, dt, weights)
    # x_n = phi^n x0 for n = 0..steps by doubling: rows [x_0..x_{m-1}] then times phi^m
    X = np.array(x0, dtype=np.float64)[None, :]
    power = phi
    with np.errstate(over="ignore", invalid="ignore"):
        while X.shape[0] <= steps:
            X = np.vstack([X, X @ power.T])
            power = power @ power
        X = X[:steps + 1]
        size = np.sqrt(np.sum(X[1:, :observed] ** 2, axis=1))
    bad = ~np.isfinite(size) | (size > DIVERGED_NORM)
    if np.any(bad):  # an overflowed phi^m only ever shows where the state is huge anyway
        return penalty((int(np.argmax(bad)) + 1) * dt, duration_s)
    head = X[:steps]
    return float(np.einsum("ni,ij,nj->", head, W, head))


def paper_fitness(model: LinearModel, zeta: float, wn: float, delay_s: float,
                  variant: Variant, *, x0: Sequence[float] = DEFAULT_X0,
                  duration_s: float = 10.0, dt: float = DEFAULT_DT) -> float:
    """The paper-style fitness (module docstring) of the pole placement (zeta, wn in rad/s)."""
    x0_arr = np.asarray(x0, dtype=np.float64)
    if x0_arr.shape != (N_PLANT,):
        raise ConfigError(f"x0 must hold the six plant states, got shape {x0_arr.shape}")
    if not (dt > 0 and duration_s > 0):
        raise ConfigError("duration and dt must be positive")
    try:
        K = place_gains(model, zeta, wn).K
    except ConfigError:  # pair on a pendulum pole: unrealizable, ranks below everything
        return penalty(0.0, duration_s)
    loop = pade_closed_loop(model, K, delay_s, variant)
    if not loop.pade_feeds_plant:
        # x7 cannot act on the plant states: simulate those alone (x7 itself grows as
        # e^{2t/Gamma} and would overflow for nothing)
        return squared_error(loop.A_cl[:N_PLANT, :N_PLANT], x0_arr, duration_s, dt)
    return squared_error(loop.A_cl, np.append(x0_arr, 0.0), duration_s, dt)


def _fitness_at(model: LinearModel, delay_s: float, variant: Variant, x0: tuple[float, ...],
                duration_s: float, dt: float, z: np.ndarray) -> float:
    return paper_fitness(model, float(z[0]), float(z[1]), delay_s, variant, x0=x0,
                         duration_s=duration_s, dt=dt)


@dataclass(frozen=True, eq=False)
class PaperTuning:
    """One bat run on the paper's fitness: the tuned (zeta, wn), its gain and the wall time."""

    delay_s: float
    variant: Variant
    zeta: float
    wn: float  # rad/s
    fitness: float
    gains: Gains
    computation_s: float  # wall time of the whole bat run, s
    result: BatResult


def tune_paper(delay_s: float, variant: Variant, *, model: LinearModel | None = None,
               bounds: Sequence[tuple[float, float]] = PAPER_BOUNDS, seed: int = 0,
               population: int = 20, generations: int = 20,
               x0: Sequence[float] = DEFAULT_X0, duration_s: float = 10.0,
               dt: float = DEFAULT_DT, executor: Executor | None = None) -> PaperTuning:
    """Tune (zeta, wn) with the bat algorithm (paper's Table I settings) on paper_fitness.

    ``executor``: evaluate each generation's candidates through ``executor.map`` (the fitness
    is a picklable partial, so a process pool works). Default: in this thread.
    """
    model = model or LinearModel.upright()
    _check_delay(delay_s)
    _check_variant(variant)
    fitness = functools.partial(_fitness_at, model, float(delay_s), variant,
                                tuple(float(v) for v in x0), float(duration_s), float(dt))
    batch = None if executor is None else (lambda xs: list(executor.map(fitness, xs)))
    start = time.perf_counter()
    result = bat_minimize(fitness, bounds, population=population, generations=generations,
                          seed=seed, evaluate_batch=batch)
    elapsed = time.perf_counter() - start
    zeta, wn = (float(v) for v in result.best_x)
    return PaperTuning(delay_s=float(delay_s), variant=variant, zeta=zeta, wn=wn,
                       fitness=result.best_fitness, gains=place_gains(model, zeta, wn),
                       computation_s=elapsed, result=result)
