"""A software delay stage, for buses that cannot delay frames by themselves.

python-can's ``virtual`` interface and a real CAN adapter deliver at once; a vcan delays only
with netem (``dip-rig vcan up``). So that the same ``--delay`` works on every bus, the stage
holds each received frame on a delayed ID and releases it at its rx time: the bus's receive
timestamp plus the configured latency of its ID (:meth:`RigConfig.latency_ns`). Every
receiving process applies it, to its own echoed frames too, so senders and receivers agree on
each frame's rx time as they do with netem. Frames on IDs without latency pass at once (so they
may overtake held ones, as netem's per-ID bands let them); frames of one ID keep their order.

Fixed latencies only: random jitter would differ between the processes that receive one frame,
so the stage refuses it (netem's jitter is one draw per frame for every receiver).

Call sequence: ``DelayStage(rig)`` -> per received frame ``hold(can_id, rx_ns, item)``: a
release time (the stage keeps it) or None (not delayed: handle it now) -> ``due(now_ns)``
yields the released ones in release order; ``next_release_ns`` bounds how long to sleep.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from typing import Generic, TypeVar

from rig.errors import ConfigError
from rig.rig_config import RigConfig

T = TypeVar("T")


class DelayStage(Generic[T]):
    """Holds items of delayed CAN IDs until their release time (run-clock ns)."""

    def __init__(self, rig: RigConfig) -> None:
        if rig.latency_jitter_ns:
            raise ConfigError("the software delay stage makes fixed delays only; for jitter "
                              "use netem (dip-rig vcan up --jitter)")
        self._rig = rig
        self._latency: dict[int, int] = {}
        self._held: list[tuple[int, int, T]] = []  # (release, seq, item)
        self._seq = 0

    def latency_ns(self, can_id: int) -> int:
        ns = self._latency.get(can_id)
        if ns is None:
            ns = self._latency[can_id] = self._rig.latency_ns(can_id)
        return ns

    def hold(self, can_id: int, rx_ns: int, item: T, *, always: bool = False) -> int | None:
        """Hold ``item`` received at ``rx_ns``: its release time, or None when not delayed.

        ``always``: keep an item that is not delayed too, released at ``rx_ns``, so that
        :meth:`due` yields every item in time order.
        """
        latency = self.latency_ns(can_id)
        if not latency and not always:
            return None
        self._seq += 1
        release = rx_ns + latency
        heapq.heappush(self._held, (release, self._seq, item))
        return release

    @property
    def next_release_ns(self) -> int | None:
        return self._held[0][0] if self._held else None

    def due(self, now_ns: int) -> Iterator[tuple[int, T]]:
        """(release_ns, item) of every held item due by ``now_ns``, in release order."""
        held = self._held
        while held and held[0][0] <= now_ns:
            release, _, item = heapq.heappop(held)
            yield release, item

    def __len__(self) -> int:
        return len(self._held)
