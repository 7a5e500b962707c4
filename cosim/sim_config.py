"""Configuration of the simulation around the rig: what only a simulated plant and simulated
sensors have.

The rule for what lives here rather than in :class:`rig.rig_config.RigConfig`: a setting a rig
with a real drive and real encoders would have no use for.

- ``plant_step_ns``, the FMU's communication step: a real plant has no step.
- ``encoder_noise_counts``, the noise the simulated encoders add: real encoders bring their own.

Weighed and kept in RigConfig:

- ``latency_jitter_ns`` describes the added-delay path, as the delays themselves do: netem
  makes it on a vcan in front of whatever is on the bus, and the real-time runner
  (rig.realtime.runner) waits for it when it collects the last echoes; the software delay
  stage, which can sit in front of a real drive, reads it to refuse what it cannot make.
- ``apply_at_sync`` is the RPDO1 transmission type the CANopen bring-up writes to a real drive
  (0x1400.2 = 1, at SYNC, or 255, at once).

A run log records this configuration as the ``sim`` entry of its ``config`` metadata; logs
written before it existed carry these fields in their ``rig`` entry, and
rig.logs.run_config reads them from there (:func:`sim_config_of` takes either).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

from rig.errors import ConfigError, LogFormatError
from rig.logs.run_config import LoggedConfig, rebuild
from rig.rig_config import RigConfig, finite_non_negative


@dataclass(frozen=True)
class SimConfig:
    """The simulated plant and sensors. Times in integer ns."""

    plant_step_ns: int = 1_000_000  # FMU communication step
    encoder_noise_counts: float = 0.0  # std dev of the encoders' added noise, counts (seeded
    #                                    by the rig's seed, one stream per encoder)

    def __post_init__(self) -> None:
        if self.plant_step_ns <= 0:
            raise ConfigError(f"plant_step_ns must be positive, got {self.plant_step_ns}")
        finite_non_negative(self.encoder_noise_counts, "encoder noise")

    def check(self, rig: RigConfig) -> None:
        """ConfigError unless ``rig``'s control period is a whole number of plant steps."""
        if rig.control_period_ns % self.plant_step_ns:
            raise ConfigError("the control period must be a whole number of plant steps")

    def as_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def sim_config_of(logged: LoggedConfig) -> SimConfig:
    """The simulation configuration a run log records (defaults for what it does not say);
    LogFormatError when it does not rebuild or does not fit the log's rig."""
    try:
        sim = rebuild(SimConfig, logged.sim, "the simulation configuration")
        sim.check(logged.rig)
    except (LogFormatError, ConfigError) as exc:
        raise LogFormatError(f"{logged.path}: {exc}") from exc
    return sim
