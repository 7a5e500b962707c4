"""Frames in and out of a python-can bus, as few system calls per frame as the bus allows.

The real-time runner waits for frames, takes every frame that is waiting in one go, and
sends. On most buses that is python-can's own ``recv``/``send`` (:class:`PythonCanIO`). On
SocketCAN, where python-can spends two system calls and a clock read per frame in each
direction (a ``select`` before every ``recvmsg`` and every ``send``, ``time.time()`` in
``send``), :class:`SocketcanIO` reads and writes the very socket python-can opened and
configured: one ``select`` per wake-up, then non-blocking ``recvmsg`` until the queue is
empty, and one ``send`` per frame. Measured in User-Mode Linux, where every system call is a
ptrace round trip: python-can's ``recv(0)`` 256 us a frame against 98 us for ``recvmsg``,
``send`` 273 us against ~100 us. The frames and timestamps are the same: the kernel's receive
time (SO_TIMESTAMPNS, which python-can enables), converted to seconds exactly as python-can
converts it, so both sides of a run put one frame on the same run-clock nanosecond.

Call sequence: ``frame_io(bus)`` once -> any number of ``wait(timeout_s)``, ``take()``,
``send(frame)``; the bus stays the caller's to close.
"""

from __future__ import annotations

import errno
import select
import socket
import struct
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING, NamedTuple, Protocol

from rig.bus.frames import Frame
from rig.errors import BusError

if TYPE_CHECKING:
    import can

_EFF, _RTR, _ERR = 0x8000_0000, 0x4000_0000, 0x2000_0000
# struct can_frame: id|flags, len, flags (0: classic), pad, len8_dlc (python-can writes the
# length there too), data
_CAN_FRAME = struct.Struct("=IBBxB8s")
_CAN_MTU = _CAN_FRAME.size
_TIMESPEC = struct.Struct("@ll")  # struct timespec: tv_sec, tv_nsec
_SO_TIMESTAMPNS = 35  # SOL_SOCKET option, asm-generic value (python-can enables it)
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)


class Received(NamedTuple):
    """A frame as the bus handed it over: ``timestamp_s`` is python-can's (CLOCK_REALTIME
    seconds); ``error`` marks an error frame (counted, never delivered)."""

    frame: Frame
    timestamp_s: float
    error: bool


class FrameIO(Protocol):
    """What the runner needs of a bus."""

    def wait(self, timeout_s: float) -> bool:
        """Block until a frame may be waiting or ``timeout_s`` (s) passed; True for frames."""

    def take(self) -> Iterator[Received]:
        """Every frame waiting now, oldest first, without blocking."""

    def send(self, frame: Frame) -> None:
        """Queue ``frame`` for transmission now; BusError when the bus refuses it."""


class PythonCanIO:
    """Any python-can bus, through ``recv`` and ``send``."""

    def __init__(self, bus: can.BusABC) -> None:
        import can

        self._bus, self._can_error = bus, can.CanError
        self._held: can.Message | None = None

    def wait(self, timeout_s: float) -> bool:
        if self._held is None:
            self._held = self._bus.recv(timeout_s)
        return self._held is not None

    def take(self) -> Iterator[Received]:
        msg, self._held = self._held, None
        if msg is None:
            msg = self._bus.recv(0)
        while msg is not None:
            yield Received(Frame.from_message(msg), msg.timestamp, msg.is_error_frame)
            msg = self._bus.recv(0)

    def send(self, frame: Frame) -> None:
        try:
            self._bus.send(frame.to_message())
        except self._can_error as exc:
            raise BusError(f"sending frame 0x{frame.can_id:X} failed: {exc}") from exc


class SocketcanIO:
    """A python-can SocketCAN bus, read and written on its own raw socket."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self._fd = [sock]

    def wait(self, timeout_s: float) -> bool:
        try:
            return bool(select.select(self._fd, (), (), timeout_s)[0])
        except OSError as exc:
            raise BusError(f"waiting for frames failed: {exc.strerror or exc}") from exc

    def take(self) -> Iterator[Received]:
        recvmsg, dontwait = self._sock.recvmsg, socket.MSG_DONTWAIT
        while True:
            try:
                raw, ancillary, _, _ = recvmsg(_CAN_MTU, _ANCILLARY, dontwait)
            except BlockingIOError:
                return
            except OSError as exc:
                raise BusError(f"receiving a frame failed: {exc.strerror or exc}") from exc
            yield decode_can_frame(raw, ancillary)

    def send(self, frame: Frame) -> None:
        self.send_within(frame, 0.0)

    def send_within(self, frame: Frame, timeout_s: float) -> None:
        """``send``, waiting up to ``timeout_s`` for room while the transmit buffer or queue
        is full (python-can's ``send(msg, timeout)``, in one system call where there is room:
        the replay's way onto SocketCAN)."""
        data = encode_can_frame(frame)
        deadline: float | None = None  # read the clock only once the buffer is full
        while True:
            try:
                self._sock.send(data, socket.MSG_DONTWAIT)
                return
            except BlockingIOError:
                what = "transmit buffer full"
            except OSError as exc:
                if exc.errno != errno.ENOBUFS:
                    raise BusError(f"sending frame 0x{frame.can_id:X} failed: "
                                   f"{exc.strerror or exc}") from exc
                what = "transmit queue full"
            now = time.monotonic()
            if deadline is None:
                deadline = now + timeout_s
            left = deadline - now
            if left <= 0:
                raise BusError(f"sending frame 0x{frame.can_id:X} failed: {what}")
            # the socket's buffer frees as the queue drains; a full queue shows no readiness
            time.sleep(min(left, 0.0002))


def encode_can_frame(frame: Frame) -> bytes:
    """The kernel's struct can_frame for a classic frame (RTR: data length, no data)."""
    can_id, data, extended, remote = frame
    raw_id = can_id | _EFF if extended else can_id
    if remote:
        raw_id |= _RTR
    n = len(data)
    return _CAN_FRAME.pack(raw_id, n, 0, n, data)


def decode_can_frame(raw: bytes, ancillary: list[tuple[int, int, bytes]]) -> Received:
    """A struct can_frame and its SO_TIMESTAMPNS, as :class:`Received`."""
    raw_id, dlc, _, _, payload = _CAN_FRAME.unpack_from(raw)
    extended = bool(raw_id & _EFF)
    can_id = raw_id & (0x1FFF_FFFF if extended else 0x7FF)
    timestamp = 0.0
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
            seconds, nanoseconds = _TIMESPEC.unpack_from(data)
            timestamp = seconds + nanoseconds * 1e-9  # as python-can computes it
    frame = Frame(can_id, payload[:min(dlc, 8)], extended, bool(raw_id & _RTR))
    return Received(frame, timestamp, bool(raw_id & _ERR))


def frame_io(bus: can.BusABC) -> FrameIO:
    """The fastest way in and out of ``bus`` this module knows."""
    sock = getattr(bus, "socket", None)
    if type(bus).__name__ == "SocketcanBus" and isinstance(sock, socket.socket):
        return SocketcanIO(sock)
    return PythonCanIO(bus)
