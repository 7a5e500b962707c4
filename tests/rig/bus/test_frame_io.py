"""rig.bus.frame_io against python-can: its own SocketCAN frame layout and timestamp
conversion, and its virtual bus for the generic path."""

from __future__ import annotations

import random
import socket
import struct

import can
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame

from rig.bus.frame_io import PythonCanIO, decode_can_frame, encode_can_frame, frame_io
from rig.bus.frames import Frame


def _frames(n: int) -> list[Frame]:
    rng = random.Random(7)
    out = []
    for _ in range(n):
        ext = rng.random() < 0.3
        remote = rng.random() < 0.1
        dlc = rng.randrange(9)
        cid = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
        data = b"" if remote else bytes(rng.randrange(256) for _ in range(dlc))  # as python-can
        out.append(Frame(cid, data, ext, remote))
    return out


@pytest.mark.parametrize("frame", _frames(200))
def test_the_socket_bytes_are_python_cans(frame: Frame) -> None:
    assert encode_can_frame(frame) == build_can_frame(frame.to_message())
    can_id, dlc, _, _ = dissect_can_frame(encode_can_frame(frame))
    assert (can_id & 0x1FFF_FFFF if frame.is_extended else can_id & 0x7FF, dlc) == (
        frame.can_id, len(frame.data))
    stamp = [(socket.SOL_SOCKET, 35, struct.pack("@ll", 1_765_000_000, 123_456_789))]
    back = decode_can_frame(encode_can_frame(frame), stamp)
    assert back.frame == frame and not back.error
    assert back.timestamp_s == 1_765_000_000 + 123_456_789 * 1e-9  # python-can's formula


def test_an_error_frame_is_marked() -> None:
    raw = struct.pack("=IB3x8s", 0x2000_0004, 8, bytes(8))
    assert decode_can_frame(raw, []).error


def test_the_generic_path_takes_every_waiting_frame_in_order() -> None:
    channel = f"frame-io-{random.random()}"
    with can.Bus(interface="virtual", channel=channel) as a, \
            can.Bus(interface="virtual", channel=channel) as b:
        io_a, io_b = frame_io(a), frame_io(b)
        assert isinstance(io_b, PythonCanIO)
        assert not io_b.wait(0.0)
        sent = _frames(20)
        for f in sent:
            io_a.send(f)
        assert io_b.wait(1.0)
        assert [r.frame for r in io_b.take()] == sent
        assert not io_b.wait(0.0) and list(io_b.take()) == []


def test_a_full_socket_buffer_is_waited_out_then_refused() -> None:
    """SocketcanIO on a datagram socket pair standing in for the CAN socket (the calls are the
    same: non-blocking send, the kernel's buffer full until the other end reads)."""
    import threading

    from rig.bus.frame_io import SocketcanIO
    from rig.errors import BusError

    tx, rx = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        io, frame = SocketcanIO(tx), Frame(0x123, b"\x01\x02")
        sent = 0
        with pytest.raises(BusError, match="transmit buffer full"):
            while True:  # no waiting: fills the buffer, then refuses
                io.send(frame)
                sent += 1
        assert sent > 0
        with pytest.raises(BusError, match="transmit buffer full"):
            io.send_within(frame, 0.01)  # still full when the wait ends
        drained = threading.Timer(0.02, lambda: [rx.recv(64) for _ in range(sent)])
        drained.start()
        io.send_within(frame, 5.0)  # room comes when the other end reads
        drained.join()
        assert rx.recv(64) == encode_can_frame(frame)
    finally:
        tx.close()
        rx.close()
