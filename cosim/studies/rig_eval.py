"""Judging a static state-feedback controller on the rig: does it hold the pendulum with a
given true delay, and what delay margin does the linear theory give it.

Two delays must not be confused. The rig's ``--delay`` (``command_delay_ns``) is ADDED on the
command path; the bus itself adds the frames' transmission times, so the loop the plant sees
(sensor sample at SYNC -> command at the drive) is the added delay plus a base loop delay
that is measured here from a logged episode, not assumed.
``rig.control.delay_margin.delay_margin`` speaks
of that total loop delay.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeConfig, EpisodeResult, run_episode
from cosim.virtual.episode_runner import VirtualEpisodeRunner, with_added_delay
from rig.canopen.protocol import CobId, decode_rpdo1
from rig.control.delay_margin import delay_margin
from rig.control.design import lqr_gains
from rig.control.linear_model import LinearModel
from rig.errors import ConfigError
from rig.logs.reader import read_frames
from rig.rig_config import ControllerConfig
from rig.tuning.tuner import controller_for


def gain_matrix(gains: tuple[float, ...]) -> NDArray[np.float64]:
    """K as a 1 x 6 matrix (N per SI state unit) from a ControllerConfig's gains."""
    return np.atleast_2d(np.asarray(gains, dtype=np.float64))


def lqr_controller(template: EpisodeConfig) -> ControllerConfig:
    """The LQR design for ``template``'s plant, with its output saturation."""
    return lqr_gains(LinearModel.upright(template.params)).controller(
        template.controller.max_force_n)


def measure_base_loop_delay(template: EpisodeConfig, plant: Plant) -> float:
    """The loop delay (s) of the rig with nothing added: median over a short logged episode."""
    cfg = replace(with_added_delay(template, 0.0), duration_s=0.5,
                  controller=lqr_controller(template))
    with tempfile.TemporaryDirectory() as tmp:
        result = run_episode(cfg, plant=plant, log_path=Path(tmp) / "base.mcap")
    if result.loop_delay is None or not result.loop_delay["loop"]["count"]:
        raise ConfigError("the base loop delay could not be measured: no complete loop")
    return float(result.loop_delay["loop"]["median_s"])


def first_torque_s(log_path: Path) -> float | None:
    """When the first non-zero torque command reached the drive in a logged episode (s), or
    None if none did (frames are logged on delivery)."""
    rpdo1 = int(CobId.DRIVE_RPDO1)
    for tf in read_frames(log_path):
        if tf.frame.can_id == rpdo1 and decode_rpdo1(tf.frame.data)[1] != 0:
            return tf.rx_ns * 1e-9
    return None


@dataclass(frozen=True)
class RigCheck:
    """A controller on the rig with a true delay. Times in s."""

    added_delay_s: float
    held: bool  # not fallen and settled (EpisodeResult.stabilized) over the episode
    fell: bool
    fall_time_s: float | None
    ise: float  # the rig fitness's ISE over the episode (up to the fall, if it fell)
    margin_total_s: float  # delay_margin: largest total loop delay the sampled loop survives
    margin_added_s: float  # the same as added delay on the rig: margin - base loop delay

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class RigJudge:
    """What every check shares: the episode (tilt, duration), the plant, the base delay."""

    template: EpisodeConfig  # its controller and command delay are replaced per check
    plant: Plant
    base_loop_delay_s: float

    @property
    def model(self) -> LinearModel:
        return LinearModel.upright(self.template.params)

    @property
    def period_s(self) -> float:
        return self.template.rig.control_period_ns * 1e-9

    def margin_total_s(self, gains: tuple[float, ...]) -> float:
        return delay_margin(self.model, gain_matrix(gains), self.period_s)

    @property
    def runner(self) -> VirtualEpisodeRunner:
        return VirtualEpisodeRunner(self.template, self.plant)

    def controller_for(self, zeta: float, wn: float) -> ControllerConfig:
        """The pole-placement (zeta, wn) controller for this plant and saturation."""
        return controller_for(self.template.params, self.template.controller.max_force_n,
                              zeta, wn)

    def episode(self, controller: ControllerConfig, added_delay_s: float, *,
                log_path: Path | None = None) -> EpisodeResult:
        return self.runner.run(controller, added_delay_s, log_path=log_path)

    def free_fall_time_s(self) -> float | None:
        """When the pendulum falls with no control at all (zero gains), s; None: it stays."""
        zero = ControllerConfig(gains=(0.0,) * 6)
        return self.episode(zero, 0.0).fall_time_s

    def check(self, controller: ControllerConfig, added_delay_s: float, *,
              log_path: Path | None = None) -> RigCheck:
        result = self.episode(controller, added_delay_s, log_path=log_path)
        margin = self.margin_total_s(controller.gains)
        return RigCheck(added_delay_s=added_delay_s, held=result.stabilized, fell=result.fell,
                        fall_time_s=result.fall_time_s, ise=float(result.ise),
                        margin_total_s=margin, margin_added_s=margin - self.base_loop_delay_s)
