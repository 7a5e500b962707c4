"""cosim.studies.paper_model: the paper's Pade delay model, printed and corrected, and its fitness.

References: python-control's own Pade and interconnection for the corrected loop, a scipy ODE
integration for the fitness, and
rig.control.delay_margin's exact sampled analysis for the true delay.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.studies.paper_model import (
    DEFAULT_X0,
    DIVERGED_NORM,
    PAPER_BOUNDS,
    pade_closed_loop,
    pade_filter,
    paper_fitness,
    penalty,
    tune_paper,
)
from rig.control.delay_margin import delay_margin, spectral_radius
from rig.control.design import MIRROR_SPREAD, place_gains
from rig.control.linear_model import LinearModel
from rig.errors import ConfigError
from rig.plant_params import PlantParams

PERIOD_S = 0.005  # control period for the true-delay analysis
TABLE_II = {0.02: (0.4431, 0.9248), 0.2: (0.0512, 0.4570), 2.0: (0.4013, 1.1270)}


@pytest.fixture(scope="module")
def model() -> LinearModel:
    return LinearModel.upright()


# ---- the Pade state ---------------------------------------------------------------------------


@pytest.mark.parametrize("delay", [0.02, 0.2, 2.0])
def test_printed_pade_pole_is_unstable_and_corrected_is_stable(model: LinearModel,
                                                               delay: float) -> None:
    assert pade_filter(delay, "printed").a == pytest.approx(2 / delay)
    assert pade_filter(delay, "corrected").a == pytest.approx(-2 / delay)
    K = place_gains(model, 0.5, 1.0).K
    poles = pade_closed_loop(model, K, delay, "printed").poles()
    assert np.min(np.abs(poles - 2 / delay)) < 1e-9 * (2 / delay)


def test_corrected_pade_matches_the_delay_to_first_order() -> None:
    delay = 0.2
    pf = pade_filter(delay, "corrected")
    w = np.array([1e-3, 1e-2, 1e-1]) / delay  # omega * delay << 1
    H = pf.frequency_response(w)
    x = w * delay
    np.testing.assert_allclose(np.abs(H), 1.0, atol=1e-12)  # all-pass
    np.testing.assert_allclose(np.unwrap(np.angle(H)) / -x, 1.0, atol=1e-2)
    # the phase error is third order: -2 atan(x/2) + x = x^3/12 + O(x^5)
    np.testing.assert_allclose((np.angle(H) + x) / x**3, 1 / 12, rtol=1e-2)


def test_corrected_loop_matches_python_control_interconnection(model: LinearModel) -> None:
    delay = 0.2
    K = place_gains(model, 0.4, 1.2).K
    num, den = control.pade(delay, 1)
    pade = control.ss(control.tf(num, den))
    plant = control.ss(model.A, model.B, np.eye(6), np.zeros((6, 1)))
    loop = control.feedback(control.series(pade, plant), control.ss([], [], [], K))
    ours = pade_closed_loop(model, K, delay, "corrected").poles()
    ref = control.poles(loop)
    np.testing.assert_allclose(np.sort_complex(ours), np.sort_complex(ref), rtol=1e-7, atol=1e-7)


# ---- the fitness -----------------------------------------------------------------------------


def test_fitness_matches_an_ode_integration(model: LinearModel) -> None:
    delay, zeta, wn, T = 0.02, 0.6, 1.5, 4.0
    loop = pade_closed_loop(model, place_gains(model, zeta, wn).K, delay, "corrected")

    def rhs(_t: float, z: np.ndarray) -> np.ndarray:
        x = z[:7]
        return np.append(loop.A_cl @ x, np.sum(x[:6] ** 2))

    sol = solve_ivp(rhs, (0, T), np.append(np.append(DEFAULT_X0, 0.0), 0.0), method="DOP853",
                    rtol=1e-11, atol=1e-13)
    got = paper_fitness(model, zeta, wn, delay, "corrected", duration_s=T, dt=0.05)
    assert got == pytest.approx(sol.y[-1, -1], rel=1e-7)


def test_printed_fitness_does_not_depend_on_the_delay(model: LinearModel) -> None:
    # x7 feeds nothing, so the plant never sees the "delay": the same number for every Gamma
    values = {paper_fitness(model, 0.4431, 0.9248, d, "printed") for d in (0.02, 0.2, 2.0)}
    assert len(values) == 1
    assert paper_fitness(model, 0.4431, 0.9248, 0.02, "corrected") != values.pop()


def test_divergence_scores_finite_above_every_stable_loop_and_earlier_is_worse(
        model: LinearModel) -> None:
    T = 10.0
    stable = paper_fitness(model, 0.4431, 0.9248, 0.02, "corrected", duration_s=T)
    diverged = paper_fitness(model, 0.4431, 0.9248, 0.2, "corrected", duration_s=T)
    assert stable < DIVERGED_NORM**2 * T < 2 * DIVERGED_NORM**2 * T <= diverged
    assert math.isfinite(diverged)
    assert penalty(1.0, T) > penalty(2.0, T) > DIVERGED_NORM**2 * T


# ---- against the true delay ---------------------------------------------------------------


def test_small_delay_pade_and_true_delay_agree_stable(model: LinearModel) -> None:
    # the paper's own row for 0.02 s: stable with the Pade in the loop, and with the delay
    # itself (margin about 32 ms at a 5 ms period)
    K = place_gains(model, *TABLE_II[0.02]).K
    assert pade_closed_loop(model, K, 0.02, "corrected").plant_stable()
    margin = delay_margin(model, K, PERIOD_S, max_delay_s=0.1)
    assert margin == pytest.approx(0.0320, abs=2e-4)  # 32.0 ms: the analysis's figure


@pytest.mark.parametrize("delay", [0.2, 2.0])
def test_long_delay_printed_says_stable_true_delay_says_unstable(model: LinearModel,
                                                                  delay: float) -> None:
    # Found: with the paper's own Table II gains, the printed model reports the plant states
    # stable (they are the delay-free loop), the true delay is unstable, and the corrected
    # Pade is unstable too (a fast real pole near +30 / +45 rad/s for 0.2 / 2.0 s).
    K = place_gains(model, *TABLE_II[delay]).K
    assert pade_closed_loop(model, K, delay, "printed").plant_stable()
    assert spectral_radius(model, K, PERIOD_S, delay) > 1.0
    assert not pade_closed_loop(model, K, delay, "corrected").plant_stable()


def test_no_placement_in_the_bounds_survives_a_corrected_pade_of_0_2_s(
        model: LinearModel) -> None:
    for zeta in np.linspace(*PAPER_BOUNDS[0], 6):
        for wn in np.linspace(*PAPER_BOUNDS[1], 6):
            K = place_gains(model, zeta, wn).K
            assert not pade_closed_loop(model, K, 0.2, "corrected").plant_stable()


# ---- tuning --------------------------------------------------------------------------------


def test_tune_paper_small_budget(model: LinearModel) -> None:
    kw: dict[str, Any] = dict(population=6, generations=3, seed=1)
    a = tune_paper(0.02, "printed", **kw)
    b = tune_paper(2.0, "printed", **kw)
    assert (a.zeta, a.wn, a.fitness) == (b.zeta, b.wn, b.fitness)  # the delay plays no part
    (zlo, zhi), (wlo, whi) = PAPER_BOUNDS
    assert zlo <= a.zeta <= zhi and wlo <= a.wn <= whi
    assert a.fitness == a.result.best_fitness and a.computation_s > 0
    np.testing.assert_array_equal(a.gains.K, place_gains(model, a.zeta, a.wn).K)
    with ThreadPoolExecutor(max_workers=2) as ex:
        c = tune_paper(0.02, "corrected", executor=ex, **kw)
    d = tune_paper(0.02, "corrected", **kw)
    assert (c.zeta, c.wn, c.fitness) == (d.zeta, d.wn, d.fitness)


@pytest.mark.parametrize("call", [
    lambda m: pade_filter(0.0, "corrected"),
    lambda m: pade_filter(-0.1, "printed"),
    lambda m: pade_filter(0.1, "exact"),  # type: ignore[arg-type]
    lambda m: pade_closed_loop(m, np.ones((1, 5)), 0.1, "corrected"),
    lambda m: paper_fitness(m, 0.5, 1.0, 0.1, "corrected", x0=(0.0,)),
    lambda m: paper_fitness(m, 0.5, 1.0, 0.1, "corrected", duration_s=1.0, dt=0.3),
])
def test_bad_inputs_raise_config_error(model: LinearModel, call: object) -> None:
    with pytest.raises(ConfigError):
        call(model)  # type: ignore[operator]


def test_pole_placement_works_with_friction() -> None:
    """With cart and joint friction the open-loop spectrum is no longer symmetric; the design
    mirrors the two unstable modes and the closed loop has exactly the poles asked for."""
    friction = LinearModel.upright(PlantParams(f=0.5, b1=0.01, b2=0.01))
    unstable = sorted(e.real for e in friction.open_loop_eigenvalues() if e.real > 1e-6)
    gains = place_gains(friction, 0.6, 1.5)
    want = [complex(-0.9, 1.2), complex(-0.9, -1.2)] + [
        complex(-s * f) for s in unstable for f in (1.0, MIRROR_SPREAD)]
    got = np.linalg.eigvals(friction.A - friction.B @ gains.K)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(np.array(want)),
                               rtol=1e-6, atol=1e-6)
