"""python-can log format for dip-rig MCAP run logs, suffix ``.mcap``.

Registered through the ``can.io.message_writer`` / ``can.io.message_reader`` entry points
(pyproject.toml), so ``can.Logger("run.mcap")``, ``can.LogReader("run.mcap")``,
``python -m can.logger -f run.mcap`` and ``python -m can.player run.mcap`` read and write the
same file format as :class:`rig.logs.writer.RunLogWriter`. python-can looks a suffix up in its own
table first, then loads the entry point and calls the class with ``file=path`` and the
caller's keyword arguments (the logger CLI always passes ``append``).

Timestamps: python-can has float seconds, the log integer ns. :func:`s_to_ns` rounds to the
microsecond when that gives back the same float, else to the nearest ns; :func:`ns_to_s` is
the correctly rounded quotient. So ``ns_to_s(s_to_ns(t)) == t`` for every timestamp at us
resolution (all a SocketCAN bus gives), epoch-scale included, and for run-clock times at ns
resolution below about 4e6 s; ``s_to_ns(ns_to_s(n)) == n`` for those ns in turn.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from typing import Any, BinaryIO

import can
from can.io.generic import MessageReader, MessageWriter

from rig.errors import ConfigError, LogFormatError, ProtocolError
from rig.logs.reader import check_log, read_topic
from rig.logs.writer import TOPIC_FRAMES, Compression, RunLogWriter

_NS_PER_S = 1_000_000_000


def s_to_ns(timestamp_s: float) -> int:
    """python-can seconds → integer ns (see the module docstring for the rounding)."""
    try:
        us_ns = round(timestamp_s * 1e6) * 1000
        if us_ns / _NS_PER_S == timestamp_s:
            return us_ns
        num, den = float(timestamp_s).as_integer_ratio()
    except (ValueError, OverflowError, TypeError) as exc:
        raise LogFormatError(f"timestamp {timestamp_s!r} s is not a finite number") from exc
    return (2 * num * _NS_PER_S + den) // (2 * den)  # nearest ns of the float's exact value


def ns_to_s(t_ns: int) -> float:
    """Integer ns → python-can seconds, correctly rounded."""
    return t_ns / _NS_PER_S


def _channel_name(channel: Any) -> str:
    return "" if channel is None else str(channel)


def _channel_value(frame_id: str) -> str | int | None:
    # python-can channels are often ints (BLF, ASC): give back what went in.
    if not frame_id:
        return None
    return int(frame_id) if frame_id.isdigit() else frame_id


class McapWriter(MessageWriter):
    """Logs python-can messages to ``/can/frames`` of a dip-rig MCAP log.

    Each message is stored with tx_ns = rx_ns = ``s_to_ns(msg.timestamp)``, sender "" and
    ``header.frame_id`` = ``str(msg.channel)`` ("" for None). Classic CAN only: a CAN FD
    message raises :class:`ProtocolError`. The direction (``is_rx``) is not kept.

    The open chunk is written at least every ``flush_interval_s`` seconds of wall time (checked
    when a message arrives), so a killed logger on a quiet bus loses about that much;
    ``chunk_size`` bounds it on a busy one. Unknown keyword arguments (bus options the CLI
    passes along) are ignored, as python-can's own writers do.
    """

    def __init__(
        self,
        file: str | os.PathLike[str] | BinaryIO,
        append: bool = False,
        *,
        chunk_size: int = 64 * 1024,
        compression: Compression = "zstd",
        flush_interval_s: float = 1.0,
        **kwargs: Any,
    ) -> None:
        if append:
            raise ConfigError("an MCAP log cannot be appended to; write a new file")
        self._log = RunLogWriter(file, chunk_size=int(chunk_size), compression=compression,
                                 frame_id="")
        self._log.metadata("source", {"writer": "rig.logs.can_plugin.McapWriter",
                                      "python_can": can.__version__})
        self._flush_interval_s = float(flush_interval_s)
        self._next_flush = time.monotonic() + self._flush_interval_s

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_fd or len(msg.data) > 8:
            raise ProtocolError(
                f"CAN FD message 0x{msg.arbitration_id:X} does not fit a classic CAN log")
        t_ns = s_to_ns(msg.timestamp)
        self._log.raw_frame(
            msg.arbitration_id, bytes(msg.data), t_ns, t_ns,
            is_extended=msg.is_extended_id, is_remote=msg.is_remote_frame,
            is_error=msg.is_error_frame, dlc=msg.dlc, frame_id=_channel_name(msg.channel),
        )
        now = time.monotonic()
        if now >= self._next_flush:
            self._log.flush()
            self._next_flush = now + self._flush_interval_s

    def file_size(self) -> int:
        """Bytes written so far (the open chunk not counted)."""
        return self._log.bytes_written

    def stop(self) -> None:
        """Finish the file (summary, index, footer). Idempotent."""
        self._log.close()


class McapReader(MessageReader):
    """Iterates the ``/can/frames`` messages of a dip-rig MCAP log as python-can messages.

    Timestamps are ``ns_to_s(rx_ns)``; ``channel`` comes back from ``header.frame_id`` (an int
    when it is all digits, None when empty). Reads a log cut short by a killed writer up to
    its last complete chunk; damage raises :class:`LogFormatError`.
    """

    def __init__(self, file: str | os.PathLike[str], **kwargs: Any) -> None:
        if not isinstance(file, (str, os.PathLike)):
            raise ConfigError("McapReader reads from a path, not from an open file")
        check_log(file)  # fail here, not in the middle of a replay
        self._path = file

    def __iter__(self) -> Iterator[can.Message]:
        for _, d in read_topic(self._path, TOPIC_FRAMES):
            try:
                remote = bool(d["is_rtr"])
                dlc = int(d["dlc"])
                yield can.Message(
                    timestamp=ns_to_s(int(d["rx_ns"])),
                    arbitration_id=int(d["id"]),
                    is_extended_id=bool(d["is_extended"]),
                    is_remote_frame=remote,
                    is_error_frame=bool(d["is_error"]),
                    dlc=dlc,
                    data=b"" if remote else bytes(d["data"][:dlc]),
                    channel=_channel_value(str(d["header"]["frame_id"])),
                    is_rx=True,
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise LogFormatError(f"{os.fspath(self._path)}: a frame lacks a field: {exc}") \
                    from exc

    def stop(self) -> None:
        """Nothing to release: each iteration opens and closes the file itself."""
