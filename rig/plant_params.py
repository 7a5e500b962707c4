"""Physical parameters of the double inverted pendulum on a cart.

The single Python source of the defaults: the FMU's model descriptions take their start values
from here, and a test checks that the C code's defaults agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from rig.errors import ConfigError


@dataclass(frozen=True)
class PlantParams:
    """Plant parameters; the names are the FMU's parameter names.

    Defaults: the lab set of Bogdanov (2004), uniform rods (l = L/2, J = m L^2 / 12).
    """

    Mc: float = 1.5  # cart mass, kg
    m1: float = 0.5  # lower link mass, kg
    m2: float = 0.75  # upper link mass, kg
    L1: float = 0.5  # lower link length, m
    L2: float = 0.75  # upper link length, m
    l1: float = 0.25  # lower pivot to centre of mass, m
    l2: float = 0.375  # upper pivot to centre of mass, m
    J1: float = 0.5 * 0.5**2 / 12  # lower link inertia about its centre of mass, kg m^2
    J2: float = 0.75 * 0.75**2 / 12  # upper link inertia about its centre of mass, kg m^2
    f: float = 0.0  # cart viscous friction, N s/m
    b1: float = 0.0  # lower joint viscous friction, N m s/rad
    b2: float = 0.0  # upper joint viscous friction, N m s/rad
    g: float = 9.81  # gravity, m/s^2
    track_limit: float = 1.0  # cart travel each side of the origin, m

    @classmethod
    def uniform_rods(cls, Mc: float, m1: float, m2: float, L1: float, L2: float,
                     **others: float) -> PlantParams:
        """Parameters for uniform rods of the given masses (kg) and lengths (m)."""
        return cls(Mc=Mc, m1=m1, m2=m2, L1=L1, L2=L2, l1=L1 / 2, l2=L2 / 2,
                   J1=m1 * L1**2 / 12, J2=m2 * L2**2 / 12, **others)

    def validated(self) -> PlantParams:
        """Self, after checking the values the FMU would refuse; raises ConfigError."""
        may_be_zero = {"J1", "J2", "f", "b1", "b2", "g"}
        for name, value in self.as_dict().items():
            if not math.isfinite(value) or value < 0 or (value == 0 and name not in may_be_zero):
                raise ConfigError(f"plant parameter {name}={value!r} must be finite and "
                                  f"{'non-negative' if name in may_be_zero else 'positive'}")
        if self.l1 > self.L1:
            raise ConfigError(f"plant parameter l1={self.l1} lies beyond the link (L1={self.L1})")
        if self.l2 > self.L2:
            raise ConfigError(f"plant parameter l2={self.l2} lies beyond the link (L2={self.L2})")
        return self

    def with_values(self, **changes: float) -> PlantParams:
        """A copy with some parameters changed; unknown names raise ConfigError."""
        unknown = set(changes) - set(parameter_names())
        if unknown:
            raise ConfigError(f"unknown plant parameter(s): {', '.join(sorted(unknown))}")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        # not dataclasses.asdict: it deep-copies each float (every episode's plant start)
        return {name: getattr(self, name) for name in _NAMES}


def parameter_names() -> list[str]:
    """The FMU parameter names, in declaration order."""
    return list(_NAMES)


_NAMES = tuple(f.name for f in fields(PlantParams))
