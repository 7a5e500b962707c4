"""A controller that knows its loop delay: it predicts the state the plant will be in when
its command takes effect, and feeds that back (a Smith-predictor-like state predictor).

Timing (the same as :mod:`rig.control.delay_margin`):
the sensors sample at t_n = n Ts and command u[n]
reaches the drive D seconds later, held there until the next one arrives. With
D = k Ts + r (0 <= r < Ts), over [t_n, t_n + D] the drive applies u[n-k-1] for the first r
seconds, then u[n-k], ..., u[n-1] for a whole period each. The exact zero-order-hold solution
of x' = A x + B u over that interval is

    x(t_n + D) = e^{A D} x[n] + sum_{j=1..k+1} H_j u[n-j],
    H_j = e^{A (j-1) Ts} Gamma(Ts)   (j = 1..k),     H_{k+1} = e^{A k Ts} Gamma(r),
    Gamma(t) = int_0^t e^{A s} ds B,

and the command is u[n] = -K x(t_n + D). With the model and D exact this places the
delay-free sampled loop's poles; the prediction, though, runs the unstable plant open loop
over D, so an error in D (or in the model) grows like e^{10.4 D} (docs/PHYSICS.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rig.control.controller import ControllerNode
from rig.control.delay_margin import split_delay, zoh_parts
from rig.control.linear_model import LinearModel
from rig.plant_state import STATE_NAMES
from rig.rig_config import ControllerConfig, RigConfig

Matrix = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Prediction:
    """x(t_n + D) = phi x[n] + H @ [u[n-1], ..., u[n-k-1]] (module docstring)."""

    phi: Matrix  # 6x6, e^{A D}
    H: Matrix  # 6 x (k+1), column j-1 is H_j
    delay_s: float

    def __call__(self, x: NDArray[np.float64], in_flight: NDArray[np.float64]) -> Matrix:
        return np.asarray(self.phi @ x + self.H @ in_flight, dtype=np.float64)

    @property
    def depth(self) -> int:
        """How many past commands the prediction needs (k + 1)."""
        return int(self.H.shape[1])


def prediction(model: LinearModel, period_s: float, delay_s: float) -> Prediction:
    """The predictor's matrices for loop delay ``delay_s`` and control period ``period_s`` (s)."""
    A, B = model.A, model.B
    k, r = split_delay(delay_s, period_s)
    phi_ts, gamma_ts = zoh_parts(A, B, period_s)
    _, gamma_r = zoh_parts(A, B, r)
    cols = []
    power = np.eye(A.shape[0])  # e^{A (j-1) Ts}
    for _ in range(k):
        cols.append(power @ gamma_ts)
        power = phi_ts @ power
    cols.append(power @ gamma_r)  # H_{k+1}: zero when r = 0, kept for a fixed depth
    phi_d, _ = zoh_parts(A, B, delay_s)
    return Prediction(phi=phi_d, H=np.hstack(cols), delay_s=float(delay_s))


class PredictorControllerNode(ControllerNode):
    """ControllerNode that feeds back the predicted state instead of the measured one.

    Frames, enable sequence, saturation and logging are ControllerNode's; only the state the
    command is computed from changes. ``loop_delay_s`` is the TOTAL loop delay it assumes
    (sample at the sensors -> command at the drive, s): the added delay plus the bus's own.
    The commands in flight are the forces the drive will really apply: saturated, zero
    before the drive is enabled, and rounded to the drive's torque unit. ``model`` (default:
    the default plant's) is what it predicts with. In a log, ``/controller/command`` holds the
    predicted state the command came from and ``/controller/measured`` the measured one.
    """

    def __init__(self, rig: RigConfig, controller: ControllerConfig, *, loop_delay_s: float,
                 model: LinearModel | None = None) -> None:
        super().__init__(rig, controller)
        self.prediction = prediction(model or LinearModel.upright(),
                                     rig.control_period_ns * 1e-9, loop_delay_s)
        self._in_flight = np.zeros(self.prediction.depth)  # u[n-1], u[n-2], ... (N)
        self.measured: tuple[float, ...] | None = None  # last measured state, for logs/tests

    def feedback_state(self, measured: tuple[float, ...]) -> tuple[float, ...]:
        """The predicted state at the time the command being computed takes effect."""
        self.measured = measured
        if self.port.recording():
            self.port.record("/controller/measured",
                             dict(zip(STATE_NAMES, measured, strict=True)))
        return tuple(float(v) for v in self.prediction(np.asarray(measured), self._in_flight))

    def command_sent(self, force_n: float) -> None:
        self._in_flight = np.roll(self._in_flight, 1)
        self._in_flight[0] = self._applied_force(force_n)

    def _applied_force(self, force_n: float) -> float:
        scale = self._scale  # the controller's conversions (rig.canopen.protocol.RawScale)
        return scale.torque_permille_to_force(scale.force_to_torque_permille(force_n))
