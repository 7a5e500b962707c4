"""The plant's state vector: its six variables in the one order every part uses.

The FMU's outputs and start values (cosim.plant.fmu_variables builds its table from this one),
the ``/plant/state`` fields of a run log and their schemas (rig.logs.writer), the states of
the linear model (rig.control.linear_model) and the controller's logged estimate all take
their names from :data:`STATE`; the controller side names the state without the FMU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final


@dataclass(frozen=True)
class StateVariable:
    """One state: its name, SI unit and meaning."""

    name: str
    unit: str
    description: str


STATE: Final = (
    StateVariable("x", "m", "cart position"),
    StateVariable("theta1", "rad", "lower link angle from vertical"),
    StateVariable("theta2", "rad", "upper link absolute angle from vertical"),
    StateVariable("dx", "m/s", "cart velocity"),
    StateVariable("dtheta1", "rad/s", "lower link angular velocity"),
    StateVariable("dtheta2", "rad/s", "upper link angular velocity"),
)
STATE_NAMES: Final = tuple(v.name for v in STATE)
