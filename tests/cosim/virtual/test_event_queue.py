"""The master's event queue against heapq on (time, sequence) tuples, the reference order."""

from __future__ import annotations

import heapq
import random

import pytest

from cosim.virtual.event_queue import EMPTY, EventQueue


def _noop(*args: object) -> None:
    return None


def test_interleaved_pushes_and_pops_come_out_in_heapq_order() -> None:
    rng = random.Random(7)
    queue, reference, seq = EventQueue(), [], 0
    popped, expected = [], []
    for _ in range(20_000):
        if reference and rng.random() < 0.45:
            event = queue.pop()
            popped.append((event.at_ns, event.args))
            at_ns, _, args = heapq.heappop(reference)
            expected.append((at_ns, args))
        else:
            # few distinct instants, so that ties (first scheduled, first out) are common
            at_ns = rng.randrange(-50, 50) * 1000
            seq += 1
            queue.push(at_ns, _noop, (seq,))
            heapq.heappush(reference, (at_ns, seq, (seq,)))
        assert len(queue) == len(reference)
        assert queue.next_ns() == (reference[0][0] if reference else EMPTY)
    while reference:
        event = queue.pop()
        popped.append((event.at_ns, event.args))
        at_ns, _, args = heapq.heappop(reference)
        expected.append((at_ns, args))
    assert popped == expected
    assert len(popped) > 10_000


def test_events_of_one_instant_run_in_the_order_they_were_scheduled() -> None:
    queue = EventQueue()
    for k in range(10):
        queue.push(5, _noop, (k,))
    queue.push(4, _noop, ("first",))
    assert [queue.pop().args for _ in range(11)] == [("first",)] + [(k,) for k in range(10)]


def test_an_empty_queue_says_so_and_refuses_a_pop() -> None:
    queue = EventQueue()
    assert queue.next_ns() == EMPTY and len(queue) == 0
    with pytest.raises(IndexError):
        queue.pop()
    with pytest.raises(ValueError):
        queue.push(EMPTY, _noop, ())


def test_iteration_shows_every_waiting_event_and_leaves_the_queue_as_it_was() -> None:
    queue = EventQueue()
    for t in (30, 10, 20):
        queue.push(t, _noop, (t,))
    assert sorted(event.at_ns for event in queue) == [10, 20, 30]
    assert [queue.pop().at_ns for _ in range(3)] == [10, 20, 30]
