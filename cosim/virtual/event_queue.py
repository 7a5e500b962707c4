"""The virtual-time master's event queue: calls due at integer-ns instants, earliest first,
and among those due at the same instant, first scheduled first.

A binary heap of its own instead of ``heapq`` on tuples: compiled (rig.compiled), an event is a
native object with its time and sequence number as machine integers, so a comparison is two
integer tests instead of a tuple comparison through the object protocol (about a tenth of an
episode went to heapq's comparisons). The order is the same total order either way: (time,
sequence), sequence numbers unique.

Call sequence: ``push`` any number of times; ``pop`` while ``next_ns()`` is not EMPTY. Times
may be negative (a replay's bring-up comes before the plant's t = 0).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, Final

from mypy_extensions import i64

EMPTY: Final = -(1 << 63)  # next_ns of an empty queue: no event can be due then


class Event:
    """``fn(*args)`` due at ``at_ns``; ``seq`` orders the events of one instant."""

    __slots__ = ("args", "at_ns", "fn", "seq")

    def __init__(self, at_ns: i64, seq: i64, fn: Callable[..., None],
                 args: tuple[Any, ...]) -> None:
        self.at_ns = at_ns
        self.seq = seq
        self.fn = fn
        self.args = args


def _before(a: Event, b: Event) -> bool:
    return a.at_ns < b.at_ns or (a.at_ns == b.at_ns and a.seq < b.seq)


class EventQueue:
    """Events in (time, sequence) order."""

    __slots__ = ("_heap", "_seq")

    def __init__(self) -> None:
        self._heap: list[Event] = []
        self._seq: i64 = 0

    def __len__(self) -> int:
        return len(self._heap)

    def __iter__(self) -> Iterator[Event]:
        """The waiting events, in no particular order."""
        return iter(list(self._heap))

    def next_ns(self) -> i64:
        """When the earliest event is due, ns; EMPTY when none waits."""
        heap = self._heap
        return heap[0].at_ns if heap else EMPTY

    def push(self, at_ns: i64, fn: Callable[..., None], args: tuple[Any, ...]) -> None:
        """Schedule ``fn(*args)`` at ``at_ns``, after every event already due then."""
        if at_ns == EMPTY:
            raise ValueError("no event can be due at the queue's EMPTY instant")
        self._seq += 1
        event = Event(at_ns, self._seq, fn, args)
        heap = self._heap
        heap.append(event)
        pos: i64 = len(heap) - 1
        while pos > 0:  # up from the new leaf
            parent: i64 = (pos - 1) >> 1
            above = heap[parent]
            if not _before(event, above):
                break
            heap[pos] = above
            pos = parent
        heap[pos] = event

    def pop(self) -> Event:
        """The earliest event, taken out (IndexError when the queue is empty)."""
        heap = self._heap
        last = heap.pop()
        if not heap:
            return last
        first = heap[0]
        # the last leaf goes down from the root to where it belongs
        n: i64 = len(heap)
        pos: i64 = 0
        child: i64 = 1
        while child < n:
            right = child + 1
            if right < n and _before(heap[right], heap[child]):
                child = right
            below = heap[child]
            if not _before(below, last):
                break
            heap[pos] = below
            pos = child
            child = 2 * pos + 1
        heap[pos] = last
        return first
