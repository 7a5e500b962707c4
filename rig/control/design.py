"""Full-state feedback designs for the upright pendulum: pole placement and LQR.

Pole placement follows the paper's two tuned variables, a damping factor zeta and a natural
frequency wn, which set the dominant pair -zeta wn +- j wn sqrt(1 - zeta^2) (two real poles
-wn (zeta +- sqrt(zeta^2 - 1)) when zeta >= 1). Six poles need placing; the other four are
the pendulum's own modes reflected into the left half-plane, -4.10 and -10.39 rad/s for the
default plant, the second copy of each moved 25 % further left because a single-input system
cannot have a pole of multiplicity above one. Why mirror images: among all gains that
stabilize an unstable mode, reflecting it needs the least control effort (it is what LQR
tends to as the input weight grows), so the fast pendulum poles are not pushed faster than the
physics needs. That keeps the gains, and with them the sensitivity to a transport delay, as
small as this plant allows; the dominant pair alone then shapes the cart's slow return.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from rig.control.linear_model import LinearModel
from rig.errors import ConfigError
from rig.rig_config import ControllerConfig

Matrix = NDArray[np.float64]
MIRROR_SPREAD = 1.25  # second copy of each mirrored pendulum pole, this factor further left

# Search box for the paper's two variables (the paper gives none): zeta from strongly
# underdamped to critically damped; wn (rad/s) brackets every Table II row and stays below the
# mirrored pendulum poles (4.10 and 5.13 rad/s for the default plant).
ZETA_WN_BOUNDS: tuple[tuple[float, float], tuple[float, float]] = ((0.01, 1.0), (0.1, 5.0))

DEFAULT_Q = (10.0, 100.0, 100.0, 1.0, 1.0, 1.0)  # LQR state weights, SI units squared
DEFAULT_R = 0.1  # LQR input weight, 1/N^2


@dataclass(frozen=True)
class Gains:
    """u = -K x, with how K was obtained and the closed-loop poles (rad/s)."""

    K: Matrix
    method: Literal["poles", "lqr"]
    poles: NDArray[np.complex128]
    description: str

    def as_list(self) -> list[float]:
        return [float(v) for v in np.ravel(self.K)]

    def controller(self, max_force_n: float = 100.0) -> ControllerConfig:
        """The controller configuration that runs these gains on the rig."""
        return ControllerConfig(gains=tuple(self.as_list()), max_force_n=max_force_n,
                                description=self.description)


def dominant_pair(zeta: float, wn: float) -> list[complex]:
    if not (np.isfinite(zeta) and np.isfinite(wn)) or zeta <= 0 or wn <= 0:
        raise ConfigError(f"damping factor and natural frequency must be positive, got "
                          f"zeta={zeta}, wn={wn}")
    if zeta < 1:
        wd = wn * np.sqrt(1 - zeta**2)
        return [complex(-zeta * wn, wd), complex(-zeta * wn, -wd)]
    root = np.sqrt(zeta**2 - 1)
    return [complex(-wn * (zeta - root)), complex(-wn * (zeta + root) * (1.0 + 1e-6))]


def mirrored_pendulum_poles(model: LinearModel) -> list[complex]:
    """The four non-dominant poles: reflected pendulum modes (see the module docstring)."""
    eig = model.open_loop_eigenvalues()
    # the unstable ones: friction moves the stable twins (and the cart's double zero) away
    # from -speed, so only the right half-plane holds exactly the two pendulum modes
    speeds = sorted({round(e.real, 9) for e in eig if e.real > 1e-6})
    if len(speeds) != 2:
        raise ConfigError(f"expected two unstable pendulum modes, got eigenvalues {eig}")
    return [complex(-s * f) for s in speeds for f in (1.0, MIRROR_SPREAD)]


def place_gains(model: LinearModel, zeta: float, wn: float) -> Gains:
    """Pole placement from the paper's damping factor and natural frequency (rad/s)."""
    poles = np.array(dominant_pair(zeta, wn) + mirrored_pendulum_poles(model))
    # a set, not np.unique: that imports numpy.ma on first use (11-37 ms in every process)
    if len(set(np.round(poles, 9).tolist())) < poles.size:
        raise ConfigError(f"zeta={zeta}, wn={wn} puts the dominant pair on a pendulum pole")
    K = place_single_input(model.A, model.B, poles)
    closed_loop = np.linalg.eigvals(model.A - model.B @ K).astype(np.complex128)
    return Gains(K=K, method="poles", poles=closed_loop,
                 description=f"pole placement zeta={zeta:g} wn={wn:g} rad/s")


def place_single_input(A: Matrix, B: Matrix, poles: NDArray[np.complex128]) -> Matrix:
    """The 1 x n gain K with eig(A - B K) = ``poles`` (distinct; a complex pole followed by
    its conjugate), for a single input B (n x 1).

    With one input the gain is unique, so there is nothing to optimize (scipy's place_poles
    runs its eigenvector method, 0.9 ms here; this takes 0.13 ms, a fitness evaluation of the
    tuner 7 % less). Each closed-loop eigenvector v_j, with w_j = K v_j, spans the null space
    of [A - p_j I, -B] (one dimension when (A, B) is controllable): its last right singular
    vector, exact also when p_j is an eigenvalue of A (there w_j = 0), as a mirrored
    pendulum pole of a frictionless plant is. Then K [v_1 .. v_n] = [w_1 .. w_n], solved in
    real numbers (the real and imaginary parts of a complex pair).
    """
    n = A.shape[0]
    if A.shape != (n, n) or B.shape != (n, 1) or len(poles) != n:
        raise ConfigError(f"single-input placement needs A n x n, B n x 1 and n poles, got "
                          f"{A.shape}, {B.shape} and {len(poles)}")
    p = np.asarray(poles, dtype=np.complex128)
    pencil = np.concatenate([A - p[:, None, None] * np.eye(n), np.broadcast_to(-B, (n, n, 1))],
                            axis=2)
    null = np.linalg.svd(pencil)[2][:, -1, :].conj()
    vectors, values = [], []
    j = 0
    while j < n:
        if p[j].imag == 0.0:
            vectors.append(null[j, :n].real)
            values.append(null[j, n].real)
            j += 1
        elif j + 1 < n and p[j + 1] == np.conj(p[j]):
            vectors += [null[j, :n].real, null[j, :n].imag]
            values += [null[j, n].real, null[j, n].imag]
            j += 2
        else:
            raise ConfigError(f"pole {p[j]} is not followed by its conjugate: {p}")
    try:
        return np.linalg.solve(np.array(vectors), np.array(values))[None, :]
    except np.linalg.LinAlgError as exc:
        raise ConfigError(f"the poles {p} cannot be placed: (A, B) is not controllable, or "
                          "a pole is repeated") from exc


def lqr_gains(model: LinearModel, q: tuple[float, ...] = DEFAULT_Q,
              r: float = DEFAULT_R) -> Gains:
    """Continuous-time LQR with diagonal state weights q and input weight r."""
    if len(q) != 6 or min(q) < 0 or r <= 0:
        raise ConfigError("LQR needs six non-negative state weights and a positive input weight")
    import control  # here, not at the top: it imports matplotlib and scipy.signal (2 s)

    K, _, poles = control.lqr(model.A, model.B, np.diag(q), np.array([[r]]))
    return Gains(K=np.atleast_2d(K), method="lqr", poles=np.asarray(poles),
                 description=f"LQR Q=diag{tuple(q)} R={r:g}")
