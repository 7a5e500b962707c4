"""The CAN frame as every node, bus and log in the project sees it.

A deliberately small value type: the virtual-time hot path creates one per frame, so it must
cost far less than ``can.Message``. Conversion to and from python-can lives here too, so the
real-time buses and the log plugins share one mapping.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Final, NamedTuple

if TYPE_CHECKING:
    import can


class Frame(NamedTuple):
    """One classic CAN data frame.

    ``can_id`` is the 11-bit (or 29-bit when ``is_extended``) identifier, ``data`` 0-8 bytes.
    """

    can_id: int
    data: bytes
    is_extended: bool = False
    is_remote: bool = False

    def to_message(self, timestamp_s: float = 0.0) -> can.Message:
        """The python-can message for this frame (timestamp in seconds)."""
        import can

        return can.Message(
            timestamp=timestamp_s,
            arbitration_id=self.can_id,
            data=self.data,
            is_extended_id=self.is_extended,
            is_remote_frame=self.is_remote,
        )

    @classmethod
    def from_message(cls, msg: can.Message) -> Frame:
        """The frame a python-can message carries (its timestamp is dropped)."""
        return cls(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame)


#: ``new_frame(Frame, (can_id, data, is_extended, is_remote))`` is ``Frame(...)`` without the
#: named tuple's Python-level ``__new__`` (an interpreted call per frame in the compiled hot
#: path), for a caller that has all four fields.
new_frame: Final = tuple.__new__

#: The ``sender`` of a frame this process did not send (the other side's, a real drive's, a
#: stranger's): its queueing time is not known, so it is logged with ``tx_ns == rx_ns``.
FOREIGN = ""


class TimedFrame(NamedTuple):
    """A frame with the times the bus saw it, in integer nanoseconds of the run's clock.

    ``tx_ns`` is when the sender queued it, ``rx_ns`` when receivers got it; ``sender`` names
    the node that sent it.
    """

    frame: Frame
    tx_ns: int
    rx_ns: int
    sender: str
