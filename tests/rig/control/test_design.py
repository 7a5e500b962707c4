"""Single-input pole placement against scipy's place_poles (an independent implementation)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import place_poles

from rig.control.design import (
    ZETA_WN_BOUNDS,
    dominant_pair,
    mirrored_pendulum_poles,
    place_gains,
    place_single_input,
)
from rig.control.linear_model import LinearModel
from rig.errors import ConfigError
from rig.plant_params import PlantParams

FRICTION = PlantParams(f=0.3, b1=0.02, b2=0.01)  # the stable twins leave the mirrored poles


def _poles(model: LinearModel, zeta: float, wn: float) -> np.ndarray:
    return np.array(dominant_pair(zeta, wn) + mirrored_pendulum_poles(model))


def _pole_error(model: LinearModel, K: np.ndarray, poles: np.ndarray) -> float:
    placed = np.sort_complex(np.linalg.eigvals(model.A - model.B @ K))
    want = np.sort_complex(poles)
    return float(np.max(np.abs(placed - want) / np.abs(want)))


@pytest.mark.parametrize("params", [PlantParams(), FRICTION], ids=["frictionless", "friction"])
def test_gains_match_scipy_over_the_tuning_box(params: PlantParams) -> None:
    # frictionless, the mirrored poles are eigenvalues of A: the case a plain inverse misses
    model = LinearModel.upright(params)
    rng = np.random.default_rng(7)
    (z_lo, _), (w_lo, w_hi) = ZETA_WN_BOUNDS
    gain_err, pole_err = 0.0, 0.0
    for zeta, wn in [(z_lo, w_lo), (0.5, 1.0), (0.999999, 2.0)] + [
            (rng.uniform(z_lo, 0.99), rng.uniform(w_lo, w_hi)) for _ in range(200)]:
        poles = _poles(model, zeta, wn)
        K = place_single_input(model.A, model.B, poles)
        ref = place_poles(model.A, model.B, poles).gain_matrix
        gain_err = max(gain_err, float(np.max(np.abs(K - ref)) / np.max(np.abs(ref))))
        pole_err = max(pole_err, _pole_error(model, K, poles))
    assert gain_err < 1e-10  # measured 1e-13 (the largest)
    assert pole_err < 1e-9  # measured 8e-11 (scipy's gains: 1e-11)


@pytest.mark.parametrize("wn", [0.1, 1.5699, 5.0])
def test_a_double_real_pair_is_placed_as_well_as_scipy_does(wn: float) -> None:
    # zeta = 1 (the tuning's best, at its bound) splits the pair by 1e-6: ill-conditioned for
    # any method, so each is held to the other's accuracy
    for params in (PlantParams(), FRICTION):
        model = LinearModel.upright(params)
        poles = _poles(model, 1.0, wn)
        K = place_single_input(model.A, model.B, poles)
        ref = place_poles(model.A, model.B, poles).gain_matrix
        assert _pole_error(model, K, poles) < max(5 * _pole_error(model, ref, poles), 1e-12)
        assert np.max(np.abs(K - ref)) / np.max(np.abs(ref)) < 1e-5  # measured 1e-6


def test_place_gains_uses_it() -> None:
    model = LinearModel.upright()
    gains = place_gains(model, 0.5, 1.0)
    ref = place_poles(model.A, model.B, _poles(model, 0.5, 1.0)).gain_matrix
    np.testing.assert_allclose(gains.K, ref, rtol=1e-9)
    assert gains.K.shape == (1, 6)


def test_bad_placements_are_config_errors() -> None:
    model = LinearModel.upright()
    poles = _poles(model, 0.5, 1.0)
    with pytest.raises(ConfigError, match="conjugate"):
        place_single_input(model.A, model.B, poles[[0, 2, 1, 3, 4, 5]])
    with pytest.raises(ConfigError, match="n poles"):
        place_single_input(model.A, model.B, poles[:5])
    with pytest.raises(ConfigError, match="n x 1"):
        place_single_input(model.A, np.hstack([model.B, model.B]), poles)
    with pytest.raises(ConfigError, match="not controllable"):
        place_single_input(model.A, np.zeros((6, 1)), poles)


def test_a_dominant_pair_on_a_pendulum_pole_is_refused() -> None:
    # zeta = 1 puts the pair at -wn (and 1e-6 beyond): wn at a mirrored pole's speed is a
    # double pole that a single input cannot place; 1e-11 away still is (poles compared to 9
    # decimals), 1e-6 away is not
    model = LinearModel.upright()
    speed = -mirrored_pendulum_poles(model)[0].real
    for wn in (speed, speed + 1e-11):
        with pytest.raises(ConfigError, match="on a pendulum pole"):
            place_gains(model, 1.0, wn)
    assert place_gains(model, 1.0, speed + 1e-6).K.shape == (1, 6)
