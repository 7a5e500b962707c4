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

import random
from collections.abc import Callable

from mypy_extensions import i64

from cosim.virtual.event_queue import EventQueue
from rig.bus.frames import Frame
from rig.bus.wire_timing import transmission_table
from rig.rig_config import RigConfig

Deliver = Callable[[Frame, str, int, int], None]  # frame, sender, tx_ns, rx_ns


class _Waiting:
    """A frame queued for the bus by ``sender`` at ``queued_ns``."""

    __slots__ = ("can_id", "frame", "queued_ns", "sender")

    def __init__(self, can_id: i64, frame: Frame, sender: str, queued_ns: int) -> None:
        self.can_id = can_id  # the frame's, as a machine integer for the insertion's compares
        self.frame = frame
        self.sender = sender
        self.queued_ns = queued_ns


class VirtualCanBus:
    """The wire. ``events`` is the master's event queue, where each frame's delivery waits
    (``deliver(frame, sender, tx_ns, rx_ns)`` at rx_ns). ``arbitrate_at`` (ns, or None) is
    the next arbitration."""

    def __init__(self, rig: RigConfig, events: EventQueue) -> None:
        self.rig = rig
        self._events = events
        # in arbitration order (ID, then first queued first): a few frames, a sorted list
        self._waiting: list[_Waiting] = []
        self._busy_until = 0
        self.arbitrate_at: int | None = None
        self._jitter = rig.latency_jitter_ns
        self._rng = random.Random(f"{rig.seed}:bus")
        # by data length, then extended (+9): a list, where a dict wanted a tuple key hashed
        table = transmission_table(rig.bitrate)
        self._tx_ns = [table[n, ext] for ext in (False, True) for n in range(9)]
        # latency_of's answers: an 11-bit ID's by list index (-1 until asked), others by key
        self._std_latency = [-1] * 0x800
        self._latency: dict[int, int] = {}
        self.deliver: Deliver = lambda frame, sender, tx, rx: None
        self.busy_ns = 0
        self.frames = 0
        self.max_queue = 0

    def latency_of(self, can_id: int) -> int:
        if 0 <= can_id < 0x800:
            ns = self._std_latency[can_id]
            if ns < 0:
                ns = self._std_latency[can_id] = self.rig.latency_ns(can_id)
            return ns
        found = self._latency.get(can_id)
        if found is None:
            found = self._latency[can_id] = self.rig.latency_ns(can_id)
        return found

    def submit(self, frame: Frame, sender: str, now_ns: int) -> None:
        """A node queues a frame at ``now_ns``."""
        waiting = self._waiting
        can_id: i64 = frame.can_id
        pos = len(waiting)  # after every frame of a lower or the same ID (queued earlier)
        while pos > 0 and waiting[pos - 1].can_id > can_id:
            pos -= 1
        waiting.insert(pos, _Waiting(can_id, frame, sender, now_ns))
        if len(waiting) > self.max_queue:
            self.max_queue = len(waiting)
        if self.arbitrate_at is None:
            self.arbitrate_at = self._busy_until if self._busy_until > now_ns else now_ns

    def arbitrate(self, now_ns: int) -> None:
        """The bus is idle at now_ns: the lowest waiting ID takes it; deliver after the wire."""
        first = self._waiting.pop(0)
        frame, sender, tx_ns = first.frame, first.sender, first.queued_ns
        n = len(frame.data)
        if n > 8:
            raise ValueError(f"a classic CAN frame carries 0-8 data bytes, not {n}: {frame}")
        end = now_ns + self._tx_ns[n + 9 if frame.is_extended else n]
        self._busy_until = end
        self.busy_ns += end - now_ns
        self.frames += 1
        latency = self.latency_of(frame.can_id)
        if self._jitter:
            latency += self._rng.randint(0, self._jitter)
        self._events.push(end + latency, self.deliver, (frame, sender, tx_ns, end + latency))
        self.arbitrate_at = end if self._waiting else None
