"""The virtual-time rig as an :class:`rig.tuning.episode_runner.EpisodeRunner`.

Each worker (thread or process) loads the plant FMU once and reuses it for every episode it
runs (loading costs about a millisecond, an episode tens); the runner itself holds only the
template episode, so it pickles to process and Dask workers.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace
from pathlib import Path

from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeConfig, EpisodeResult, run_episode
from rig.plant_params import PlantParams
from rig.rig_config import ControllerConfig

_local = threading.local()  # one loaded plant per worker thread/process


def worker_plant(step_ns: int) -> Plant:
    """This worker's plant, loaded on first use, for a communication step of ``step_ns``."""
    plant = getattr(_local, "plant", None)
    if plant is None or plant.step_ns != step_ns:
        plant = _local.plant = Plant(step_ns=step_ns)
    return plant


def with_added_delay(cfg: EpisodeConfig, added_delay_s: float) -> EpisodeConfig:
    """``cfg`` with ``added_delay_s`` (s) on the command path, feedback delay kept."""
    return replace(cfg, rig=cfg.rig.with_command_delay(added_delay_s))


@dataclass(frozen=True)
class VirtualEpisodeRunner:
    """Episodes of ``template`` (its controller and command delay replaced per run), on the
    worker's own plant unless ``plant`` is given (then one thread only)."""

    template: EpisodeConfig
    plant: Plant | None = None

    @property
    def params(self) -> PlantParams:
        return self.template.params

    @property
    def max_force_n(self) -> float:
        return self.template.controller.max_force_n

    @property
    def duration_s(self) -> float:
        return self.template.duration_s

    @property
    def deterministic(self) -> bool:
        return True  # virtual time; the bus jitter, faults and noise seeded by the config

    def run(self, controller: ControllerConfig, added_delay_s: float, *,
            log_path: Path | None = None, measure_delay: bool = False,
            ise_bound: float | None = None) -> EpisodeResult:
        cfg = replace(with_added_delay(self.template, added_delay_s), controller=controller)
        plant = self.plant or worker_plant(cfg.sim.plant_step_ns)
        return run_episode(cfg, plant=plant, log_path=log_path, measure_delay=measure_delay,
                           ise_bound=ise_bound)
