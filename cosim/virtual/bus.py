"""A discrete-event CAN bus in virtual time: arbitration, bit timing, latency, bus load.

A frame queued at t waits until the bus is idle, then competes with every other waiting frame:
the lowest identifier wins (CAN's bitwise arbitration), ties go to the earlier queued. It then
occupies the bus for its worst-case-stuffed length at the bit rate, and is delivered to the
receivers ``latency`` later (the configured per-ID latency plus seeded jitter): a gateway or a
receive stack that holds the frame, without holding the wire.

Arbitration at an instant happens after every other event of that instant, so frames that
several nodes send in reaction to the same SYNC really contend. It is not an event in the
master's queue: ``arbitrate_at`` says when the bus next arbitrates, and the master calls
:meth:`VirtualCanBus.arbitrate` once every event before that instant and at it has run.
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Callable

from rig.bus.frames import Frame
from rig.bus.wire_timing import transmission_table
from rig.rig_config import RigConfig

Deliver = Callable[[Frame, str, int, int], None]  # frame, sender, tx_ns, rx_ns


class VirtualCanBus:
    """The wire. ``schedule(t, order, fn, *args)`` is the master's event queue: at time t it
    calls ``fn(*args)``. ``arbitrate_at`` (ns, or None) is the next arbitration."""

    def __init__(self, rig: RigConfig, schedule: Callable[..., None]) -> None:
        self.rig = rig
        self._schedule = schedule
        self._waiting: list[tuple[int, int, Frame, str, int]] = []  # heap: id, seq, ...
        self._seq = 0
        self._busy_until = 0
        self.arbitrate_at: int | None = None
        self._jitter = rig.latency_jitter_ns
        self._rng = random.Random(f"{rig.seed}:bus")
        self._tx_ns = transmission_table(rig.bitrate)
        self._latency: dict[int, int] = {}
        self.deliver: Deliver = lambda frame, sender, tx, rx: None
        self.busy_ns = 0
        self.frames = 0
        self.max_queue = 0

    def latency_of(self, can_id: int) -> int:
        ns = self._latency.get(can_id)
        if ns is None:
            ns = self._latency[can_id] = self.rig.latency_ns(can_id)
        return ns

    def submit(self, frame: Frame, sender: str, now_ns: int) -> None:
        """A node queues a frame at ``now_ns``."""
        self._seq += 1
        waiting = self._waiting
        heapq.heappush(waiting, (frame.can_id, self._seq, frame, sender, now_ns))
        if len(waiting) > self.max_queue:
            self.max_queue = len(waiting)
        if self.arbitrate_at is None:
            self.arbitrate_at = self._busy_until if self._busy_until > now_ns else now_ns

    def arbitrate(self, now_ns: int) -> None:
        """The bus is idle at now_ns: the lowest waiting ID takes it; deliver after the wire."""
        _, _, frame, sender, tx_ns = heapq.heappop(self._waiting)
        end = now_ns + self._tx_ns[len(frame.data), frame.is_extended]
        self._busy_until = end
        self.busy_ns += end - now_ns
        self.frames += 1
        latency = self._latency.get(frame.can_id)  # latency_of, inlined
        if latency is None:
            latency = self.latency_of(frame.can_id)
        if self._jitter:
            latency += self._rng.randint(0, self._jitter)
        self._schedule(end + latency, 0, self.deliver, frame, sender, tx_ns, end + latency)
        self.arbitrate_at = end if self._waiting else None
