"""Who gets a frame: the one delivery rule of both clocks.

A frame goes to every node whose acceptance filter (``Node.accepts``) holds its key
(:func:`rig.bus.node.frame_key`: 11-bit and 29-bit identifiers never match each other),
except the node that sent it, as on a bus, through ``Node.deliver`` (which refuses what the
node cannot decode). The virtual-time master (cosim.virtual.master) and the real-time runner
(rig.realtime.runner) both deliver through :class:`Delivery`; neither has a rule of its own.

Call sequence: ``Delivery(nodes)`` once the nodes are known -> ``deliver(frame, sender,
rx_ns)`` per frame.
"""

from __future__ import annotations

from collections.abc import Sequence

from rig.bus.frames import Frame
from rig.bus.node import Node, deliver_frame, frame_key


class Delivery:
    """The nodes that accept each key, in the order they were given."""

    __slots__ = ("_receivers", "_standard")

    def __init__(self, nodes: Sequence[Node]) -> None:
        receivers: dict[int, list[Node]] = {}
        for node in nodes:
            for key in node.accepts:
                receivers.setdefault(key, []).append(node)
        self._receivers = {key: tuple(found) for key, found in receivers.items()}
        # the same for the 11-bit IDs, by index: a list look-up per frame, not a dict's
        empty: tuple[Node, ...] = ()
        self._standard = [empty] * 0x800
        for key, found_for_key in self._receivers.items():
            if key < 0x800:
                self._standard[key] = found_for_key

    def receivers(self, frame: Frame) -> tuple[Node, ...]:
        """Every node that accepts ``frame`` (its sender too, if it does)."""
        return self._receivers.get(frame_key(frame), ())

    def deliver(self, frame: Frame, sender: str, rx_ns: int) -> bool:
        """Hand ``frame`` to its receivers but ``sender`` as of ``rx_ns``; whether any
        node accepts it."""
        # this runs for every frame of every episode: an 11-bit ID by list index
        cid = frame.can_id
        if frame.is_extended or not 0 <= cid < 0x800:
            found = self._receivers.get(frame_key(frame), ())
        else:
            found = self._standard[cid]
        if not found:
            return False
        self.deliver_to(found, frame, sender, rx_ns)
        return True

    @staticmethod
    def deliver_to(receivers: tuple[Node, ...], frame: Frame, sender: str, rx_ns: int) -> None:
        """Hand ``frame`` to ``receivers`` (from :meth:`receivers`) but ``sender``, as of
        ``rx_ns``: for a caller that looked them up already."""
        for node in receivers:
            if node.name != sender:
                deliver_frame(node, frame, rx_ns)
