"""The plant FMU's variables: names, value references, causality, units, start values.

This table is the contract that tools and logs rely on, and the one source of the numbering:
the FMU build (``cosim/fmu_build.py``) generates both model descriptions and the C header
``fmu_variables.h`` (value-reference enum, kinds, start values, log categories) from it.
``tests/test_fmu_contract.py`` reads the built binaries back by value reference against it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from rig.plant_params import PlantParams
from rig.plant_state import STATE

MODEL_IDENTIFIER = "DoubleInvertedPendulum"
MODEL_GUID = "{6f0c3c2e-6d1b-4d3e-9a55-5b8f0d2a7e41}"
DEFAULT_SUBSTEP_S = 1e-3  # RK6 sub-step; the FMU splits each doStep into parts no longer

Causality = Literal["input", "output", "parameter", "independent"]


@dataclass(frozen=True)
class Variable:
    """One FMI variable. ``c_name`` overrides the C enum name (``VR_`` + upper-cased name) where
    upper-casing would collide (``l1`` and ``L1``) or read badly."""

    name: str
    vr: int
    causality: Causality
    unit: str | None
    description: str
    start: float | None = None
    type: Literal["Real", "Boolean"] = "Real"
    c_name: str | None = None

    @property
    def symbol(self) -> str:
        """The value reference's name in the generated C header, e.g. ``VR_THETA1``."""
        return "VR_" + (self.c_name or self.name.upper())


@dataclass(frozen=True)
class LogCategory:
    """A log category the C code logs under (declared in both model descriptions).

    ``debug`` categories follow ``loggingOn`` (instantiate, setDebugLogging without names);
    the others (errors) are on from instantiation and go off only when named.
    """

    name: str
    symbol: str
    description: str
    debug: bool


LOG_CATEGORIES: list[LogCategory] = [
    LogCategory("logStatusError", "LOG_STATUS_ERROR",
                "errors: refused calls, invalid parameters, failed steps (status Error); on "
                "unless switched off by naming it in setDebugLogging", debug=False),
    LogCategory("logEvents", "LOG_EVENTS",
                "the cart reaching or leaving an end stop (status OK); a debug category: off "
                "unless logging is on", debug=True),
]


_DEFAULTS = PlantParams()
_P_UNITS = {"Mc": "kg", "m1": "kg", "m2": "kg", "L1": "m", "L2": "m", "l1": "m", "l2": "m",
            "J1": "kg.m2", "J2": "kg.m2", "f": "N.s/m", "b1": "N.m.s/rad", "b2": "N.m.s/rad",
            "g": "m/s2", "track_limit": "m"}
_P_TEXT = {"Mc": "cart mass", "m1": "lower link mass", "m2": "upper link mass",
           "L1": "lower link length", "L2": "upper link length",
           "l1": "lower pivot to centre of mass", "l2": "upper pivot to centre of mass",
           "J1": "lower link inertia about its centre of mass",
           "J2": "upper link inertia about its centre of mass",
           "f": "cart viscous friction", "b1": "lower joint viscous friction",
           "b2": "upper joint (relative) viscous friction", "g": "gravity",
           "track_limit": "cart travel each side of the origin (end stops)"}
_P_C_NAMES = {"l1": "LC1", "l2": "LC2", "f": "FRICTION"}  # VR_L1 is L1's; "f" alone is terse
# the state (rig.plant_state) as outputs, and its start values: x0, theta1_0, ... ("_" where
# the name ends in a digit)
OUTPUT_NAMES = [v.name for v in STATE]
START_NAMES = [v.name + ("_0" if v.name[-1].isdigit() else "0") for v in STATE]

VARIABLES: list[Variable] = [
    Variable("time", 50, "independent", "s", "simulation time"),
    Variable("F", 0, "input", "N", "horizontal force on the cart", start=0.0),
    *[Variable(v.name, 1 + i, "output", v.unit, v.description) for i, v in enumerate(STATE)],
    *[Variable(name, 10 + i, "parameter", _P_UNITS[name], _P_TEXT[name],
               start=getattr(_DEFAULTS, name), c_name=_P_C_NAMES.get(name))
      for i, name in enumerate(_P_UNITS)],
    Variable("substep", 24, "parameter", "s", "RK6 sub-step (upper bound) inside each doStep",
             start=DEFAULT_SUBSTEP_S),
    *[Variable(name, 30 + i, "parameter", v.unit, f"start value of {v.name}", start=0.0)
      for i, (name, v) in enumerate(zip(START_NAMES, STATE, strict=True))],
    Variable("at_limit", 40, "output", None, "the cart is against an end stop", type="Boolean"),
]

BY_NAME: dict[str, Variable] = {v.name: v for v in VARIABLES}
