"""rig.bus.delivery: the one rule of both clocks, on real nodes' acceptance filters."""

from __future__ import annotations

import pytest

from rig.bus.delivery import Delivery
from rig.bus.frames import Frame
from rig.bus.node import EXTENDED, Node


class _Listener(Node):
    def __init__(self, name: str, accepts: set[int]) -> None:
        super().__init__()
        self.name, self.accepts, self.got = name, frozenset(accepts), []

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        self.got.append((frame.can_id, now_ns))


def test_a_frame_goes_to_every_acceptor_but_its_sender() -> None:
    a, b, c = _Listener("a", {0x181}), _Listener("b", {0x181, 0x201}), _Listener("c", {0x201})
    delivery = Delivery([a, b, c])
    assert delivery.deliver(Frame(0x181, bytes(6)), "a", 7)
    assert (a.got, b.got, c.got) == ([], [(0x181, 7)], [])
    assert not delivery.deliver(Frame(0x300, b""), "x", 8)  # nobody accepts it


def test_29_bit_and_11_bit_identifiers_never_match() -> None:
    node = _Listener("n", {0x201})
    delivery = Delivery([node])
    assert not delivery.receivers(Frame(0x201, bytes(4), is_extended=True))
    delivery.deliver(Frame(0x201, bytes(4), is_extended=True), "x", 1)
    assert node.got == []
    assert delivery.receivers(Frame(0x201, bytes(4))) == (node,)
    # and the other way: a 29-bit acceptor gets the 29-bit frame only, also for an ID that
    # fits 11 bits (the 11-bit ones are looked up by index, the rest by key)
    wide = _Listener("w", {0x201 | EXTENDED, 0x1ABCDEF | EXTENDED})
    delivery = Delivery([node, wide])
    assert delivery.deliver(Frame(0x201, bytes(4)), "x", 2)
    assert delivery.deliver(Frame(0x201, bytes(4), is_extended=True), "x", 3)
    assert delivery.deliver(Frame(0x1ABCDEF, b"", is_extended=True), "x", 4)
    assert not delivery.deliver(Frame(0x1ABCDEF, b""), "x", 5)  # no 11-bit frame has it
    assert (node.got, wide.got) == ([(0x201, 2)], [(0x201, 3), (0x1ABCDEF, 4)])


class _ClassNamed(Node):
    name = "by_class"
    accepts = frozenset({0x181})

    def __init__(self) -> None:
        super().__init__()
        self.got: list[int] = []

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        self.got.append(frame.can_id)


def test_a_node_named_by_class_attributes_is_delivered_to_and_named() -> None:
    # Compiled (rig.compiled), Node's attributes are slots that a plain-Python subclass's
    # class attributes do not reach unless Node copies them in.
    node = _ClassNamed()
    delivery = Delivery([node])
    assert delivery.receivers(Frame(0x181, b"")) == (node,)
    assert delivery.deliver(Frame(0x181, b""), "other", 3)
    assert node.got == [0x181]
    delivery.deliver(Frame(0x181, b""), "by_class", 4)  # its own frame: not to it
    assert node.got == [0x181]


def test_a_class_attribute_of_the_wrong_type_is_refused_at_construction() -> None:
    class _SetAccepts(Node):
        accepts = {0x181}  # type: ignore[assignment]  # noqa: RUF012  (a set: compiled, lost)

    with pytest.raises(TypeError, match="accepts must be a frozenset"):
        _SetAccepts()
