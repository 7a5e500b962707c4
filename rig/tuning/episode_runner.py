"""The seam between a tuner and the rig it tunes on: an episode runner.

A tuner (the bat algorithm, the baselines, the delay-limit bisections) needs only this: run
one whole episode with this controller and this much delay added on the command path, and say
how it went. Who runs it is not its business: the virtual-time rig in ``cosim`` implements the
protocol today; a real-time runner driving a real drive can implement it later, and the same
tuner then tunes on hardware.

Call sequence: any number of ``run`` calls, in any order, from any worker. Runners are sent
to worker processes by the process and Dask executors, so they must pickle, and load what
they need (an FMU, a bus) lazily in each worker.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from rig.plant_params import PlantParams
from rig.rig_config import ControllerConfig


class EpisodeOutcome(Protocol):
    """What a tuner reads of an episode. Times in s; ``ise`` is the integral of squared state
    error over the episode (up to the fall, if it fell)."""

    @property
    def fell(self) -> bool: ...

    @property
    def stabilized(self) -> bool: ...

    @property
    def fall_time_s(self) -> float | None: ...

    @property
    def ise(self) -> float: ...

    @property
    def pruned(self) -> bool:
        """Stopped early because its ISE passed the run's ``ise_bound`` (then ``ise`` is the
        ISE so far, and the episode neither fell nor stabilized as far as it ran)."""

    def as_dict(self) -> dict[str, object]: ...


class EpisodeRunner(Protocol):
    """Runs whole episodes of one set-up (plant, start tilt, duration) with any controller."""

    @property
    def params(self) -> PlantParams:
        """The plant's parameters, which the controller designs use."""

    @property
    def max_force_n(self) -> float:
        """The controller's output saturation, N."""

    @property
    def duration_s(self) -> float:
        """How long an episode runs unless the pendulum falls first, s."""

    @property
    def deterministic(self) -> bool:
        """Whether an episode with the same controller and delay is the same episode every
        time (virtual time: yes; hardware: no): a tuner may then reuse an earlier one."""

    def run(self, controller: ControllerConfig, added_delay_s: float, *,
            log_path: Path | None = None, measure_delay: bool = False,
            ise_bound: float | None = None) -> EpisodeOutcome:
        """One episode with ``controller`` and ``added_delay_s`` (s) on the command path;
        with ``log_path``, every frame is logged there (and, with ``measure_delay``, the
        loop delay measured from it). With ``ise_bound``, the episode may stop (``pruned``)
        as soon as its running ISE exceeds the bound, unless it fell at that step."""
