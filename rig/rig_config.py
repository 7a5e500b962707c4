"""Configuration of one rig: timing, bus, delays, sensors, drive; and of its controller.

Everything a run on the rig needs to be reproduced is here (plus the plant parameters and the
FMU, and for a simulated plant cosim.sim_config's SimConfig: the settings a real drive and real
encoders have no use for), and all of it is written to the run's MCAP metadata.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Literal

from rig.canopen.protocol import CobId, Scaling, feedback_in_si
from rig.errors import ConfigError

# The command path: frames from the controller to the drive. The feedback path: the TPDOs.
COMMAND_IDS: tuple[int, ...] = (int(CobId.DRIVE_RPDO1),)
FEEDBACK_IDS: tuple[int, ...] = (int(CobId.DRIVE_TPDO1), int(CobId.DRIVE_TPDO2),
                                 int(CobId.ENC_LOWER_TPDO1), int(CobId.ENC_UPPER_TPDO1))
NS = 1_000_000_000


#: The longest time the rig takes, ns (about 146 years): room for sums of times in the u64 ns
#: of MCAP, and no OverflowError from ``round`` (1e300 s is refused, not converted).
MAX_NS = 1 << 62


def seconds_to_ns(seconds: float, what: str) -> int:
    """Seconds (float, from the user) to integer ns, refusing negatives, NaN, inf and times
    beyond :data:`MAX_NS`."""
    if not (seconds >= 0 and math.isfinite(seconds)):
        raise ConfigError(f"{what} must be a finite, non-negative number of seconds, "
                          f"got {seconds!r}")
    if seconds * NS > MAX_NS:
        raise ConfigError(f"{what} must be at most {MAX_NS / NS:.3g} s, got {seconds!r}")
    return round(seconds * NS)


def finite_non_negative(value: float, what: str) -> float:
    """``value`` when finite and not negative; ConfigError naming ``what`` otherwise."""
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{what} must be finite and not negative, got {value!r}")
    return value


@dataclass(frozen=True)
class RigConfig:
    """The rig around the plant. Times in integer ns, rates in bit/s."""

    control_period_ns: int = 5_000_000  # SYNC period
    bitrate: int = 500_000
    command_delay_ns: int = 0  # added latency on COMMAND_IDS
    feedback_delay_ns: int = 0  # added latency on FEEDBACK_IDS
    latency_by_id: tuple[tuple[int, int], ...] = ()  # (CAN ID, ns) overrides
    latency_jitter_ns: int = 0  # uniform extra latency 0..jitter per frame (seeded; netem's
    #                             on a vcan, the virtual bus's in simulation)
    scaling: Scaling = field(default_factory=Scaling)
    apply_at_sync: bool = False  # drive latches the torque at the next SYNC (CST style)
    upper_encoder: Literal["relative", "absolute"] = "relative"  # joint encoder: theta2-theta1
    heartbeat_period_ns: int = 100_000_000
    heartbeat_timeout_ns: int = 250_000_000  # drive quick-stops without controller heartbeat
    # Supervision, in control periods: the drive quick-stops when no RPDO / SYNC came for
    # this many periods; the controller when no complete feedback set came for this many.
    rpdo_timeout_periods: int = 3
    sync_timeout_periods: int = 3
    feedback_timeout_periods: int = 2
    faults: tuple[str, ...] = ()  # fault manipulator specs (rig.bus.faults), e.g. "drop:p=0.1"
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("control_period_ns", "bitrate", "heartbeat_period_ns",
                     "heartbeat_timeout_ns"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        object.__setattr__(self, "faults", tuple(self.faults))  # JSON gives a list back
        for name in ("rpdo_timeout_periods", "sync_timeout_periods", "feedback_timeout_periods"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("command_delay_ns", "feedback_delay_ns", "latency_jitter_ns"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must not be negative, got {getattr(self, name)}")
        if self.upper_encoder not in ("relative", "absolute"):
            raise ConfigError(f"upper_encoder must be 'relative' or 'absolute', got "
                              f"{self.upper_encoder!r}")
        for can_id, ns in self.latency_by_id:
            if ns < 0:
                raise ConfigError(f"latency of CAN ID {can_id:#x} must not be negative, got {ns}")

    def latency_ns(self, can_id: int) -> int:
        """Added latency of a frame with this ID (before jitter), ns."""
        for cid, ns in self.latency_by_id:
            if cid == can_id:
                return ns
        if can_id in COMMAND_IDS:
            return self.command_delay_ns
        if can_id in FEEDBACK_IDS:
            return self.feedback_delay_ns
        return 0

    @property
    def max_latency_ns(self) -> int:
        """The largest added latency of any path or ID (before jitter), ns."""
        return max([self.command_delay_ns, self.feedback_delay_ns,
                    *(ns for _, ns in self.latency_by_id)])

    def feedback_state(self, position_inc: int, velocity_inc_s: int, lower: int,
                       lower_s: int, upper: int, upper_s: int
                       ) -> tuple[float, float, float, float, float, float]:
        """[x, theta1, theta2, dx, dtheta1, dtheta2] (m, rad, m/s, rad/s) from one feedback
        set's raw values: the drive's cart position (increments) and velocity (increments/s),
        each encoder's position (counts) and speed (counts/s); with ``upper_encoder``
        relative, the upper encoder measures the joint (theta2 - theta1)."""
        return feedback_in_si(*self.scaling.feedback_factors, self.upper_encoder == "relative",
                              position_inc, velocity_inc_s, lower, lower_s, upper, upper_s)

    def with_delay(self, command_s: float = 0.0, feedback_s: float = 0.0) -> RigConfig:
        return replace(self, command_delay_ns=seconds_to_ns(command_s, "command delay"),
                       feedback_delay_ns=seconds_to_ns(feedback_s, "feedback delay"))

    def with_command_delay(self, command_s: float) -> RigConfig:
        """This rig with ``command_s`` (s) on the command path, the feedback delay kept."""
        return replace(self, command_delay_ns=seconds_to_ns(command_s, "command delay"))

    def as_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


@dataclass(frozen=True)
class ControllerConfig:
    """Full-state feedback u = -K x (K in SI units: N/m, N/rad, N s/m, N s/rad)."""

    gains: tuple[float, ...]  # six of them
    max_force_n: float = 100.0  # controller-side output saturation
    description: str = ""
    reenable: bool = False  # after a safe stop, enable again (fault reset included) when able

    def __post_init__(self) -> None:
        if len(self.gains) != 6 or not all(abs(g) < float("inf") for g in self.gains):
            raise ConfigError(f"need six finite gains, got {self.gains}")
        if not self.max_force_n > 0:
            raise ConfigError("max force must be positive")

    def as_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)
