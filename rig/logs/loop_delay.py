"""The loop delay a run really had, measured from its frames (tx/rx times), not assumed.

Each control cycle the sensors sample when SYNC reaches them, and the command takes effect
when the drive's RPDO1 reaches the drive. The controller answers every complete feedback set
with one RPDO1, so the i-th RPDO1 closes the loop opened by the i-th SYNC.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable
from dataclasses import asdict, dataclass

from rig.bus.frames import FOREIGN, TimedFrame
from rig.canopen.protocol import CobId
from rig.numeric import nearest_rank
from rig.rig_config import FEEDBACK_IDS

_SYNC, _RPDO1 = int(CobId.SYNC), int(CobId.DRIVE_RPDO1)
_FEEDBACK = frozenset(FEEDBACK_IDS)


@dataclass(frozen=True)
class LatencyStats:
    """Seconds: median, minimum, maximum and 99th percentile over ``count`` samples."""

    count: int
    median_s: float
    min_s: float
    max_s: float
    p99_s: float

    @classmethod
    def of(cls, samples_ns: list[int]) -> LatencyStats:
        if not samples_ns:
            return cls(0, float("nan"), float("nan"), float("nan"), float("nan"))
        s = sorted(samples_ns)
        return cls(len(s), statistics.median(s) * 1e-9, s[0] * 1e-9, s[-1] * 1e-9,
                   nearest_rank(s, 0.99) * 1e-9)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class LoopDelays:
    loop: LatencyStats  # SYNC at the sensors -> RPDO1 at the drive
    command: LatencyStats  # RPDO1 tx -> rx
    feedback: LatencyStats  # TPDO tx -> rx

    def as_dict(self) -> dict[str, dict[str, float]]:
        return {"loop": self.loop.as_dict(), "command": self.command.as_dict(),
                "feedback": self.feedback.as_dict()}


def measure_loop_delays(frames: Iterable[TimedFrame]) -> LoopDelays:
    syncs: list[int] = []
    commands: list[int] = []
    command_lat: list[int] = []
    feedback_lat: list[int] = []
    for tf in frames:
        cid = tf.frame.can_id
        if cid == _SYNC:
            syncs.append(tf.rx_ns)
        elif cid == _RPDO1:
            commands.append(tf.rx_ns)
            if tf.sender != FOREIGN:  # a foreign frame's tx time is not known
                command_lat.append(tf.rx_ns - tf.tx_ns)
        elif cid in _FEEDBACK and tf.sender != FOREIGN:
            feedback_lat.append(tf.rx_ns - tf.tx_ns)
    loop = [rx - s for s, rx in zip(syncs, commands, strict=False)]
    return LoopDelays(LatencyStats.of(loop), LatencyStats.of(command_lat),
                      LatencyStats.of(feedback_lat))
