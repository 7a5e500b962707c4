"""Write one run's log as an MCAP file: raw CAN frames, decoded signals, the plant's true state
and the run's configuration, on channels that Foxglove shows without custom code.

Layout of a dip-rig log (MCAP profile ``"dip-rig"``; every time is integer ns of the run's clock):

- ``/can/frames``: JSON, one message per frame, shaped like ROS ``can_msgs/Frame`` plus
  ``tx_ns``, ``rx_ns`` and ``sender``. MCAP ``log_time`` = rx_ns, ``publish_time`` = tx_ns.
- ``/plant/state``: the FMU's true state (m, rad, m/s, rad/s), applied force (N) and
  ``at_limit``; JSON, or packed ROS 1 (``state_encoding="ros1"``: exact and 4x cheaper).
- any signal topic: one channel per topic, its schema made from the first message's keys;
  JSON, or packed ROS 1 float64 fields (``signal_encoding="ros1"``: exact, NaN kept, 0.4x the
  cost, the chunk's share included).
- metadata records: the run's configuration and provenance, and ``summary`` written by
  :meth:`RunLogWriter.close`.

Why a writer of our own: mcap's ``Writer.add_message`` alone costs 5.4 us per message here,
this writer's 0.95 us (5.7x); the rig's whole hot path (encoding included) is 1.6 us a message
here against 5.9 us on mcap's writer (3.7x; ``benchmarks/bench_log.py``, mcap 1.6). Reading and
recovery are on mcap's own readers (rig.logs.reader). :class:`McapFileWriter` packs each
message record with one precompiled ``struct`` call and the JSON comes from cached templates;
the file is the same spec-conformant MCAP (chunks, message indexes, summary, CRCs), which the
tests read back with mcap's own reader.

What a SIGKILL loses: every record reaches the OS with one ``write()`` as soon as it is
complete (header, schemas, channels and metadata at once; messages when their chunk closes), so
a killed writer loses only the open chunk: less than ``chunk_size`` bytes of uncompressed
message records. A frame record is 200-265 B, a plant state 226 B in JSON or 88 B in ROS 1, so
at the default 64 KiB that is at most 327 frames, and in the rig's 1 kHz mix (1 state and 1.4
frames per ms) about 113 ms of run time (150 ms with ROS 1 states). :meth:`McapFileWriter.flush`
closes the chunk early where wall time should bound the loss. Power loss is another matter:
nothing here calls fsync.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
from array import array
from collections.abc import Mapping, Sequence
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from types import TracebackType
from typing import IO, Any, Final, Literal, cast

from rig.bus.frames import Frame, TimedFrame
from rig.errors import ConfigError, LogFormatError
from rig.logs.crc import crc32
from rig.plant_state import STATE, STATE_NAMES

PROFILE: Final = "dip-rig"
TOPIC_FRAMES: Final = "/can/frames"
TOPIC_STATE: Final = "/plant/state"
#: Channel metadata key telling what a channel carries: "frames", "plant_state" or "signals".
KIND_KEY: Final = "dip_rig.kind"

Compression = Literal["zstd", "lz4", "none"]
#: How ``/plant/state`` and the signal topics store their numbers: JSON text, or packed ROS 1.
Encoding = Literal["json", "ros1"]

MAGIC: Final = b"\x89MCAP0\r\n"
OP_HEADER: Final = 0x01
OP_FOOTER: Final = 0x02
OP_SCHEMA: Final = 0x03
OP_CHANNEL: Final = 0x04
OP_MESSAGE: Final = 0x05
OP_CHUNK: Final = 0x06
OP_MESSAGE_INDEX: Final = 0x07
OP_CHUNK_INDEX: Final = 0x08
OP_STATISTICS: Final = 0x0B
OP_METADATA: Final = 0x0C
OP_METADATA_INDEX: Final = 0x0D
OP_SUMMARY_OFFSET: Final = 0x0E
OP_DATA_END: Final = 0x0F

#: opcode, record length, channel id, sequence, log_time, publish_time: a message record's head.
_MSG_HEAD: Final = struct.Struct("<BQHIQQ").pack
_MSG_HEAD_SIZE: Final = 31
_U32: Final = struct.Struct("<I").pack
_U64: Final = struct.Struct("<Q").pack
_SEQ_MASK: Final = 0xFFFFFFFF

_uint = {"type": "integer", "minimum": 0}
_bool = {"type": "boolean"}

#: JSON schema of ``/can/frames`` messages: ROS ``can_msgs/Frame`` plus the bus's times.
FRAME_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "dip_rig/CanFrame",
    "description": "A classic CAN frame as ROS can_msgs/Frame, with the run's tx/rx times in ns",
    "type": "object",
    "properties": {
        "header": {
            "type": "object",
            "properties": {
                "stamp": {
                    "type": "object",
                    "description": "reception time (rx_ns) as sec + nsec",
                    "properties": {
                        "sec": _uint,
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
                    },
                    "required": ["sec", "nsec"],
                    "additionalProperties": False,
                },
                "frame_id": {"type": "string", "description": "CAN interface name"},
            },
            "required": ["stamp", "frame_id"],
            "additionalProperties": False,
        },
        "id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF},
        "is_rtr": _bool,
        "is_extended": _bool,
        "is_error": _bool,
        "dlc": {"type": "integer", "minimum": 0, "maximum": 8},
        "data": {
            "type": "array",
            "description": "payload, zero-padded to 8 bytes; dlc says how many count",
            "items": {"type": "integer", "minimum": 0, "maximum": 255},
            "minItems": 8,
            "maxItems": 8,
        },
        "tx_ns": {**_uint, "description": "when the sender queued the frame, ns"},
        "rx_ns": {**_uint, "description": "when receivers got the frame, ns"},
        "sender": {"type": "string", "description": "name of the sending node"},
    },
    "required": [
        "header", "id", "is_rtr", "is_extended", "is_error", "dlc", "data",
        "tx_ns", "rx_ns", "sender",
    ],
    "additionalProperties": False,
}

# Plain "number": Foxglove's JSON-schema reader rejects a list of types such as
# ["number", "null"]. JSON has no NaN or inf, so a non-finite value is left out of its message
# (a gap in a Foxglove plot); rig.logs.reader gives it back as NaN.
_num = {"type": "number"}
_NONFINITE = "a non-finite value (NaN, inf) is left out: JSON has no such numbers"

#: JSON schema of ``/plant/state``.
STATE_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "dip_rig/PlantState",
    "description": f"True state of the double inverted pendulum on a cart; {_NONFINITE}",
    "type": "object",
    "properties": {
        **{v.name: {**_num, "description": f"{v.description}, {v.unit}"} for v in STATE},
        "force_n": {**_num, "description": "force applied to the cart, N"},
        "at_limit": {"type": "boolean", "description": "the cart is against an end stop"},
    },
    "required": ["at_limit"],
    "additionalProperties": False,
}


#: ROS 1 message definition of ``/plant/state`` with ``state_encoding="ros1"``: the same fields
#: as :data:`STATE_SCHEMA`, packed little-endian (``struct`` "<7d?"), exact and 20x cheaper.
STATE_ROS1_MSG: Final = (
    "# True state of the double inverted pendulum on a cart, from the FMU\n"
    + "".join(f"float64 {v.name:<8} # {v.description}, {v.unit}\n" for v in STATE)
    + "float64 force_n  # force applied to the cart, N\n"
    "bool at_limit    # the cart rests against an end stop of the track\n")
STATE_ROS1: Final = struct.Struct("<7d?")


def signal_schema(topic: str, keys: Sequence[str]) -> dict[str, Any]:
    """The JSON schema of a signal topic whose messages carry ``keys``, all numbers."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"dip_rig/Signals{topic}",
        "description": f"decoded signals, all numbers; {_NONFINITE}",
        "type": "object",
        "properties": {k: _num for k in keys},
        "required": [],
        "additionalProperties": False,
    }


def signal_ros1_type(topic: str) -> str:
    """The ROS 1 type name of a signal topic's messages: ``dip_rig/Signals`` and the topic's
    words (``/controller/command``: ``dip_rig/SignalsControllerCommand``); a ROS 1 type is
    ``package/Name``, no more slashes."""
    return "dip_rig/Signals" + "".join(w[:1].upper() + w[1:]
                                       for w in re.split(r"[^A-Za-z0-9]+", topic))


def signal_ros1_msg(topic: str, keys: Sequence[str]) -> str:
    """The ROS 1 message definition of a signal topic whose messages carry ``keys``: one
    little-endian float64 each, in this order."""
    return (f"# decoded signals of {topic}, as logged (NaN and inf kept)\n"
            + "".join(f"float64 {k}\n" for k in keys))


#: A ROS 1 field name (what a ros1msg definition can name a field).
_ROS1_FIELD: Final = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


@cache
def _library() -> str:  # once a process, as rig.logs.run_meta's versions (0.4 ms a writer)
    try:
        return f"dip-rig/{version('dip-rig')} (rig.logs.writer)"
    except PackageNotFoundError:
        return "dip-rig (rig.logs.writer)"


def _str(s: str) -> bytes:
    b = s.encode()
    return _U32(len(b)) + b


def _map(d: Mapping[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in d.items())
    return _U32(len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


class McapFileWriter:
    """A chunked, indexed MCAP writer: about 1 us per message for framing, indexing and
    compression, where mcap's ``Writer`` takes 4-5 us.

    Call sequence: construct (writes magic and header) → ``register_schema`` /
    ``register_channel`` (written to the file at once, outside chunks, so even a file killed
    before its first chunk says what it holds) → ``add_message`` / ``add_metadata`` in any
    order → ``finish()`` once, which writes the open chunk, the summary (schemas, channels,
    statistics, chunk and metadata indexes) and the footer. Errors in the arguments of a
    message raise :class:`LogFormatError`; ``OSError`` from the file passes through.

    ``chunk_size`` (bytes of uncompressed message records) bounds what a SIGKILL loses: the
    open chunk. Every chunk carries the MCAP CRC32 of its records (``chunk_crc``; about 0.1 us
    a message, benchmarks/bench_log.py), which mcap's readers and ``mcap doctor`` check, and
    compressed chunks the codec's own checksum too; the data section and summary CRCs are
    always written. A flipped bit thus fails one chunk, and ``dip-rig log recover`` keeps the
    others.
    """

    def __init__(
        self,
        out: str | os.PathLike[str] | IO[bytes],
        *,
        profile: str,
        chunk_size: int = 64 * 1024,
        compression: Compression = "zstd",
        zstd_level: int = -1,
        library: str | None = None,
        chunk_crc: bool = True,
    ) -> None:
        if not isinstance(chunk_size, int) or chunk_size <= 0:
            raise ConfigError(f"chunk_size must be a positive number of bytes, not {chunk_size!r}")
        self._compress = _compressor(compression, zstd_level)
        self._compression_name = "" if compression == "none" else compression
        self._chunk_size = chunk_size
        self._chunk_crc = chunk_crc or compression == "none"
        self._owns_file = isinstance(out, (str, os.PathLike))
        # Unbuffered, so a finished chunk is in the OS (and survives SIGKILL) once written.
        self._fh: IO[bytes] = (
            open(out, "wb", buffering=0)  # closed by finish()
            if isinstance(out, (str, os.PathLike))
            else out
        )
        self._pos = 0
        self._crc = 0
        self._in_data = True
        self._finished = False
        self._buf: list[bytes] = []
        self._buf_len = 0
        self._idx: dict[int, list[int]] = {}  # per channel: log_time, offset, log_time, ...
        self._counts: dict[int, int] = {}
        self._seq: dict[int, int] = {}
        self._schema_recs: list[bytes] = []
        self._channel_recs: list[bytes] = []
        self._chunk_index_recs: list[bytes] = []
        self._metadata_index_recs: list[bytes] = []
        self._t_first = -1
        self._t_last = 0
        try:
            self._write(MAGIC + _record(OP_HEADER, _str(profile) + _str(library or _library())))
        except BaseException:
            self._close_file()
            raise

    # -- set-up -------------------------------------------------------------------------------

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema; returns its id (1, 2, ...)."""
        schema_id = len(self._schema_recs) + 1
        if schema_id > 0xFFFF:
            raise LogFormatError("an MCAP file holds at most 65535 schemas")
        rec = _record(OP_SCHEMA, struct.pack("<H", schema_id) + _str(name) + _str(encoding)
                      + _U32(len(data)) + data)
        self._write(rec)
        self._schema_recs.append(rec)
        return schema_id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str]
    ) -> int:
        """Add a channel; returns its id (1, 2, ...)."""
        channel_id = len(self._channel_recs) + 1
        if channel_id > 0xFFFF:
            raise LogFormatError("an MCAP file holds at most 65535 channels")
        rec = _record(OP_CHANNEL, struct.pack("<HH", channel_id, schema_id) + _str(topic)
                      + _str(message_encoding) + _map(metadata))
        self._write(rec)
        self._channel_recs.append(rec)
        self._idx[channel_id] = []
        self._counts[channel_id] = 0
        self._seq[channel_id] = 0
        return channel_id

    # -- data ---------------------------------------------------------------------------------

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        publish_time: int,
        data: bytes,
        sequence: int | None = None,
    ) -> None:
        """Add one message; times in integer ns. ``sequence`` defaults to a per-channel count."""
        idx = self._idx.get(channel_id)
        if idx is None:
            raise LogFormatError(f"no channel with id {channel_id} was registered")
        if sequence is None:
            sequence = self._seq[channel_id] = (self._seq[channel_id] + 1) & _SEQ_MASK
        try:
            rec = _MSG_HEAD(OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time,
                            publish_time) + data
        except struct.error as exc:
            raise LogFormatError(
                f"message times must be integer ns in [0, 2**64): {log_time!r}, {publish_time!r}"
            ) from exc
        self._buffer(idx, log_time, rec)

    def _buffer(self, idx: Any, log_time: int, rec: bytes) -> None:
        """Queue a packed message record in the open chunk, index it, close a full chunk."""
        idx.append(log_time)
        idx.append(self._buf_len)
        self._buf.append(rec)
        self._buf_len += len(rec)
        if self._buf_len >= self._chunk_size:
            self._close_chunk()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add a metadata record (written at once, outside chunks)."""
        if self._finished:
            raise LogFormatError("the log is already finished; nothing more can be written")
        rec = _record(OP_METADATA, _str(name) + _map(data))
        offset = self._pos
        self._write(rec)
        self._metadata_index_recs.append(
            _record(OP_METADATA_INDEX, struct.pack("<QQ", offset, len(rec)) + _str(name)))

    def flush(self) -> None:
        """Write the open chunk now (so a SIGKILL cannot lose it), and flush the file."""
        self._close_chunk()
        self._fh.flush()

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the file so far (the open chunk not counted)."""
        return self._pos

    @property
    def message_count(self) -> int:
        """Messages added so far, the open chunk included."""
        return sum(self._counts.values()) + len(self._buf)

    def finish(self) -> None:
        """Write the open chunk, the summary and the footer, and close a file we opened.

        Idempotent. After it, every add raises :class:`LogFormatError`.
        """
        if self._finished:
            return
        try:
            self._close_chunk()
            self._write(_record(OP_DATA_END, _U32(self._crc)))
            self._in_data = False
            self._write(self._summary_and_footer())
        finally:
            self._finished = True
            # Every later append now reaches _close_chunk, which raises: no hot-path check.
            self._chunk_size = -1
            self._close_file()

    # -- internals ----------------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        if self._finished:
            raise LogFormatError("the log is already finished; nothing more can be written")
        view = memoryview(data)
        while view:
            n = self._fh.write(view)
            view = view[n:] if n is not None else view
        if not self._owns_file:
            self._fh.flush()
        self._pos += len(data)
        if self._in_data:
            self._crc = crc32(data, self._crc)

    def _close_file(self) -> None:
        if self._owns_file:
            self._fh.close()

    def _close_chunk(self) -> None:
        if self._finished:
            raise LogFormatError("the log is already finished; nothing more can be written")
        buf = self._buf
        if not buf:
            return
        count = len(buf)
        data = b"".join(buf)
        buf.clear()
        idx = self._idx
        if sum(len(v) for v in idx.values()) != 2 * count or len(data) != self._buf_len:
            # An exception (KeyboardInterrupt) hit a hot path between its appends.
            self._rebuild_index(data)
        self._buf_len = 0
        t_min = min(min(v[0::2]) for v in idx.values() if v)
        t_max = max(max(v[0::2]) for v in idx.values() if v)
        comp = self._compress(data)
        crc = crc32(data) if self._chunk_crc else 0
        chunk = _record(
            OP_CHUNK,
            struct.pack("<QQQI", t_min, t_max, len(data), crc) + _str(self._compression_name)
            + _U64(len(comp)) + comp,
        )
        chunk_start = self._pos
        offsets: list[bytes] = []
        parts = [chunk]
        at = chunk_start + len(chunk)
        for channel_id, entries in idx.items():
            if not entries:
                continue
            packed = array("Q", entries)
            if _BIG_ENDIAN:
                packed.byteswap()
            body = packed.tobytes()
            rec = _record(OP_MESSAGE_INDEX, struct.pack("<HI", channel_id, len(body)) + body)
            offsets.append(struct.pack("<HQ", channel_id, at))
            parts.append(rec)
            at += len(rec)
            self._counts[channel_id] += len(entries) // 2
            entries.clear()
        self._write(b"".join(parts))
        offset_map = b"".join(offsets)
        self._chunk_index_recs.append(_record(
            OP_CHUNK_INDEX,
            struct.pack("<QQQQ", t_min, t_max, chunk_start, len(chunk)) + _U32(len(offset_map))
            + offset_map + _U64(at - chunk_start - len(chunk)) + _str(self._compression_name)
            + struct.pack("<QQ", len(comp), len(data)),
        ))
        self._t_first = t_min if self._t_first < 0 else min(self._t_first, t_min)
        self._t_last = max(self._t_last, t_max)

    def _rebuild_index(self, data: bytes) -> None:
        for entries in self._idx.values():
            entries.clear()
        pos = 0
        while pos < len(data):
            _, length, channel_id = struct.unpack_from("<BQH", data, pos)
            entries = self._idx[channel_id]
            entries.append(struct.unpack_from("<Q", data, pos + 15)[0])
            entries.append(pos)
            pos += 9 + length

    def _summary_and_footer(self) -> bytes:
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in self._counts.items())
        stats = _record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", sum(self._counts.values()), len(self._schema_recs),
            len(self._channel_recs), 0, len(self._metadata_index_recs),
            len(self._chunk_index_recs), max(self._t_first, 0), self._t_last,
        ) + _U32(len(counts)) + counts)
        start = self._pos
        groups = [
            (OP_SCHEMA, self._schema_recs),
            (OP_CHANNEL, self._channel_recs),
            (OP_STATISTICS, [stats]),
            (OP_CHUNK_INDEX, self._chunk_index_recs),
            (OP_METADATA_INDEX, self._metadata_index_recs),
        ]
        parts: list[bytes] = []
        summary_offsets: list[bytes] = []
        at = start
        for op, recs in groups:
            if recs:
                blob = b"".join(recs)
                summary_offsets.append(
                    _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, at, len(blob))))
                parts.append(blob)
                at += len(blob)
        parts.extend(summary_offsets)
        parts.append(struct.pack("<BQQQ", OP_FOOTER, 20, start, at))
        body = b"".join(parts)
        return body + _U32(crc32(body)) + MAGIC


_BIG_ENDIAN: Final = struct.pack("=H", 1) == b"\x00\x01"


def _compressor(compression: str, zstd_level: int) -> Any:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(
            level=zstd_level, write_checksum=True, write_content_size=True).compress
    if compression == "lz4":
        import lz4.frame

        return lambda data: lz4.frame.compress(data, content_checksum=True, store_size=True)
    if compression == "none":
        return lambda data: data
    raise ConfigError(f"compression must be 'zstd', 'lz4' or 'none', not {compression!r}")


#: a whole /plant/state message record in ROS 1: _MSG_HEAD's fields, then STATE_ROS1's
_STATE_ROS1_RECORD: Final = struct.Struct("<BQHIQQ" + STATE_ROS1.format.removeprefix("<")).pack
_STATE_ROS1_LENGTH: Final = 22 + STATE_ROS1.size  # its record's length field
_PAD: Final = tuple(bytes(8 - n) for n in range(9))
_U4H: Final = struct.Struct("<4H").unpack
_pairs_cache: list[str] = []


def _pairs() -> list[str]:
    """JSON text of every byte pair: four look-ups format a payload 2-3x faster than eight."""
    if not _pairs_cache:
        _pairs_cache.extend(f"{i & 0xFF},{i >> 8}" for i in range(65536))
    return _pairs_cache


class _SignalChannel:
    """One signal topic's channel: its keys in order, and its JSON template or ROS 1 packer."""

    __slots__ = ("channel_id", "entries", "fmt", "keys", "pack", "seq")

    def __init__(self, channel_id: int, entries: list[int], keys: tuple[str, ...],
                 fmt: str, pack: Any) -> None:
        self.channel_id = channel_id
        self.entries = entries
        self.keys = keys
        self.fmt = fmt  # JSON
        self.pack = pack  # ROS 1: struct.Struct("<Nd").pack; None for JSON
        self.seq = 0


class RunLogWriter(McapFileWriter):
    """The log of one run; a context manager that always finishes the file.

    Call sequence: construct (opens ``path`` and writes the ``/can/frames`` and
    ``/plant/state`` channels) → ``metadata`` (config, provenance; best at the start so a
    killed run keeps it) → ``frame`` / ``plant_state`` / ``signals`` from the hot loop →
    ``close(summary)`` once. Leaving the ``with`` block closes the log, on an exception too
    (the summary's ``log.exit`` then names it). One thread at a time: nothing here locks.

    All times are integer ns of the run's clock, >= 0; a message that cannot be written raises
    :class:`LogFormatError` and leaves the log as it was. ``float_digits`` is the number of
    significant digits of JSON floats: 12 (the default) is a relative error below 1e-12 at
    2/3 of the cost of 17, which round-trips every double exactly. JSON has no NaN or inf: a
    non-finite value is left out of its message and read back as NaN. ``state_encoding="ros1"``
    stores ``/plant/state`` as packed doubles instead (exact, NaN kept, ~1 us instead of
    ~3.5-5 us), ``signal_encoding="ros1"`` each signal topic whose keys are ROS 1 field names
    (a letter, then letters, digits and ``_``; a topic with other keys stays JSON, so no key
    name can stop a run; the readers decode both). ``frame_id`` is the interface name
    put in each frame's header. ``compression``: lz4 by default, the run's own logging being
    part of its loop: a 10 s episode's 5.0 MB of records take 4.7 ms to compress to 1.43 MB
    with lz4, 11.3 ms to 1.13 MB with zstd at ``zstd_level`` -1 (the fastest level that still
    compresses well; 3 saves 10% of the bytes for 10% more time); both are MCAP's standard
    codecs, which Foxglove and the mcap library read.

    SIGKILL loses at most the open chunk: under ``chunk_size`` bytes of message records (see
    the module docstring: at most 327 frames at the default 64 KiB).
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | IO[bytes],
        *,
        chunk_size: int = 64 * 1024,
        compression: Compression = "lz4",
        zstd_level: int = -1,
        float_digits: int = 12,
        frame_id: str = "can0",
        state_encoding: Encoding = "json",
        signal_encoding: Encoding = "json",
    ) -> None:
        if not isinstance(float_digits, int) or not 1 <= float_digits <= 17:
            raise ConfigError(f"float_digits must be 1..17, not {float_digits!r}")
        for name, value in (("state_encoding", state_encoding),
                            ("signal_encoding", signal_encoding)):
            if value not in ("json", "ros1"):
                raise ConfigError(f"{name} must be 'json' or 'ros1', not {value!r}")
        super().__init__(path, profile=PROFILE, chunk_size=chunk_size,
                         compression=compression, zstd_level=zstd_level)
        try:
            frames_schema = self.register_schema(
                "dip_rig/CanFrame", "jsonschema", json.dumps(FRAME_SCHEMA).encode())
            self._ch_frames = self.register_channel(
                TOPIC_FRAMES, "json", frames_schema, {KIND_KEY: "frames"})
            if state_encoding == "json":
                state_schema = self.register_schema(
                    "dip_rig/PlantState", "jsonschema", json.dumps(STATE_SCHEMA).encode())
            else:
                state_schema = self.register_schema(
                    "dip_rig/PlantState", "ros1msg", STATE_ROS1_MSG.encode())
            self._ch_state = self.register_channel(
                TOPIC_STATE, state_encoding, state_schema, {KIND_KEY: "plant_state"})
        except BaseException:
            self._close_file()
            raise
        self._idx_frames = self._idx[self._ch_frames]
        self._idx_state = self._idx[self._ch_state]
        self._seq_frames = 0
        self._seq_state = 0
        self._pairs = _pairs()
        self._frame_id = frame_id
        self._frame_id_json = json.dumps(frame_id)
        self._frame_mids: dict[str, dict[int, str]] = {}
        self._frame_mids_kept = 0
        self._data_json: dict[bytes, str] = {}
        self._float = f"%.{float_digits}g"
        fields = ",".join(f'"{k}":{self._float}' for k in (*STATE_NAMES, "force_n"))
        self._state_false = "{" + fields + ',"at_limit":false}'
        self._state_true = "{" + fields + ',"at_limit":true}'
        self._state_ros1 = state_encoding == "ros1"
        self._signals_ros1 = signal_encoding == "ros1"
        self._signals: dict[str, _SignalChannel] = {}
        self._exit = "ok"

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is not None:
            self.fail(exc)
        self.close()

    def fail(self, reason: BaseException | str) -> None:
        """Mark the run failed: :meth:`close` then writes ``log.exit`` = ``"error: ..."``
        (the exception's type and message, or ``reason``), and ``dip-rig log info`` says so.
        A run that raised or was refused after its log was opened must call it."""
        if isinstance(reason, BaseException):
            reason = f"{type(reason).__name__}: {reason}"
        self._exit = f"error: {reason}"

    @property
    def signal_encoding(self) -> Encoding:
        """How the signal topics store their numbers (the constructor's ``signal_encoding``)."""
        return "ros1" if self._signals_ros1 else "json"

    @property
    def failed(self) -> bool:
        """Whether :meth:`fail` was called (or the ``with`` block raised)."""
        return self._exit != "ok"

    # -- hot path: no helper calls, cached templates, one struct call per record -------------

    def frame(self, frame: Frame, tx_ns: int, rx_ns: int, sender: str) -> None:
        """Log one frame on ``/can/frames``: queued at ``tx_ns``, received at ``rx_ns`` (ns)."""
        try:
            can_id, data, is_extended, is_remote = frame
            n = len(data)
            if n > 8:
                raise ValueError(f"{n} data bytes")
            # per sender, by one int: a 5-tuple key took 1k instructions to build and hash
            key = (can_id << 6) | (n << 2) | (2 if is_extended else 0) | (1 if is_remote else 0)
            mids = self._frame_mids.get(sender)
            mid = mids.get(key) if mids is not None else None
            if mid is None:
                mid = self._new_frame_mid(can_id, is_extended, is_remote, sender, n, key)
            # a bus repeats its payloads (2 in 3 here); a bytearray is not a key, so not kept
            values = self._data_json.get(data) if type(data) is bytes else None
            if values is None:
                values = self._new_data_json(data, n)
            body = (
                f'{{"header":{{"stamp":{{"sec":{rx_ns // 1_000_000_000},'
                f'"nsec":{rx_ns % 1_000_000_000}}},{mid}"data":[{values}],'
                f'"tx_ns":{tx_ns},"rx_ns":{rx_ns}}}'
            ).encode()
            seq = (self._seq_frames + 1) & _SEQ_MASK
            rec = _MSG_HEAD(OP_MESSAGE, 22 + len(body), self._ch_frames, seq, rx_ns, tx_ns) + body
        except (TypeError, ValueError, IndexError, struct.error) as exc:
            raise LogFormatError(
                f"cannot log frame {frame!r} tx_ns={tx_ns!r} rx_ns={rx_ns!r} sender={sender!r}: "
                "needs 0-8 data bytes and integer ns >= 0") from exc
        self._seq_frames = seq
        idx = self._idx_frames  # _buffer, inlined (a call less per frame)
        idx.append(rx_ns)
        idx.append(self._buf_len)
        self._buf.append(rec)
        self._buf_len += len(rec)
        if self._buf_len >= self._chunk_size:
            self._close_chunk()

    def timed_frame(self, timed: TimedFrame) -> None:
        """Log a :class:`TimedFrame` (same as ``frame(*timed)``)."""
        self.frame(*timed)

    def plant_state(
        self, t_ns: int, state6: Sequence[float], force_n: float, at_limit: bool
    ) -> None:
        """Log the true plant state at ``t_ns`` (ns) on ``/plant/state``.

        ``state6`` is x (m), theta1, theta2 (rad), dx (m/s), dtheta1, dtheta2 (rad/s);
        ``force_n`` the applied force (N); ``at_limit`` whether the cart is against an end stop.
        """
        try:
            seq = (self._seq_state + 1) & _SEQ_MASK
            if self._state_ros1:  # head and body in one pack: a fixed-size record
                # the six passed on as the objects they are: unpacked into float locals, a
                # compiled build makes C doubles of them, boxed again for the pack
                q: tuple[Any, ...] = state6 if isinstance(state6, tuple) else tuple(state6)
                if len(q) != 6:
                    raise ValueError(f"{len(q)} state values")
                rec = _STATE_ROS1_RECORD(OP_MESSAGE, _STATE_ROS1_LENGTH, self._ch_state, seq,
                                         t_ns, t_ns, q[0], q[1], q[2], q[3], q[4], q[5],
                                         force_n, at_limit)
            else:
                x, th1, th2, dx, dth1, dth2 = state6
                total = x + th1 + th2 + dx + dth1 + dth2 + force_n
                if total - total == 0.0:  # all finite, in one test instead of seven
                    body = ((self._state_true if at_limit else self._state_false)
                            % (x, th1, th2, dx, dth1, dth2, force_n)).encode()
                else:
                    body = self._nonfinite_state(state6, force_n, at_limit)
                rec = _MSG_HEAD(OP_MESSAGE, 22 + len(body), self._ch_state, seq, t_ns,
                                t_ns) + body
        except (TypeError, ValueError, struct.error) as exc:
            raise LogFormatError(
                f"cannot log plant state t_ns={t_ns!r} state={state6!r} force_n={force_n!r}: "
                "needs 6 numbers, a number and integer ns >= 0") from exc
        self._seq_state = seq
        idx = self._idx_state  # _buffer, inlined (a call less per state)
        idx.append(t_ns)
        idx.append(self._buf_len)
        self._buf.append(rec)
        self._buf_len += len(rec)
        if self._buf_len >= self._chunk_size:
            self._close_chunk()

    def signals(self, topic: str, t_ns: int, values: Mapping[str, float]) -> None:
        """Log decoded signals at ``t_ns`` (ns) on ``topic``.

        The topic's channel and schema are made on first use from ``values``' keys; later
        messages must carry the same keys (any order), else :class:`LogFormatError`.
        """
        ch = self._signals.get(topic)
        if ch is None:
            ch = self._new_signal_channel(topic, values)
        try:
            if len(values) != len(ch.keys):
                raise KeyError(f"{len(values)} values for {len(ch.keys)} keys")
            given: Mapping[str, Any] = values  # Any: the numbers stay the objects they are
            vals = tuple([given[k] for k in ch.keys])
            pack = ch.pack
            if pack is not None:
                body = pack(*vals)
            elif (total := sum(vals)) - total == 0.0:
                body = (ch.fmt % vals).encode()
            else:
                body = ("{" + ",".join(f"{json.dumps(k)}:{self._float % float(v)}"
                                       for k, v in zip(ch.keys, vals, strict=True)
                                       if math.isfinite(v)) + "}").encode()
            seq = (ch.seq + 1) & _SEQ_MASK
            rec = _MSG_HEAD(OP_MESSAGE, 22 + len(body), ch.channel_id, seq, t_ns, t_ns) + body
        except (KeyError, TypeError, ValueError, struct.error) as exc:
            raise LogFormatError(
                f"cannot log signals on {topic!r} at t_ns={t_ns!r}: the topic's keys are "
                f"{list(ch.keys)}, values must be numbers, t_ns integer ns >= 0") from exc
        ch.seq = seq
        self._buffer(ch.entries, t_ns, rec)

    # -- the general path ---------------------------------------------------------------------

    def raw_frame(
        self,
        can_id: int,
        data: bytes,
        tx_ns: int,
        rx_ns: int,
        *,
        sender: str = "",
        is_extended: bool = False,
        is_remote: bool = False,
        is_error: bool = False,
        dlc: int | None = None,
        frame_id: str | None = None,
    ) -> None:
        """Log a frame that :class:`Frame` cannot carry: an error frame, a remote frame's DLC,
        another interface name. About 2x the cost of :meth:`frame`; the python-can plugin uses
        it. ``dlc`` defaults to ``len(data)``.
        """
        n = len(data)
        dlc = n if dlc is None else dlc
        if n > 8 or not 0 <= dlc <= 8 or (not is_remote and dlc != n):
            raise LogFormatError(
                f"frame 0x{can_id:X}: {n} data bytes with dlc {dlc} is not a classic CAN frame")
        self._check_id(can_id, is_extended or is_error)  # error classes use 29 bits
        body = json.dumps({
            "header": {
                "stamp": {"sec": rx_ns // 1_000_000_000, "nsec": rx_ns % 1_000_000_000},
                "frame_id": self._frame_id if frame_id is None else frame_id,
            },
            "id": can_id, "is_rtr": bool(is_remote), "is_extended": bool(is_extended),
            "is_error": bool(is_error), "sender": sender, "dlc": dlc,
            "data": list(bytes(data) + _PAD[n]), "tx_ns": tx_ns, "rx_ns": rx_ns,
        }, separators=(",", ":")).encode()
        seq = (self._seq_frames + 1) & _SEQ_MASK
        self.add_message(self._ch_frames, rx_ns, tx_ns, body, seq)
        self._seq_frames = seq

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record (run configuration, provenance): str keys and values."""
        # as objects: the compiled build would refuse a non-str with a TypeError, not this check
        items = cast(Mapping[object, object], data).items()
        bad = [k for k, v in items if not isinstance(k, str) or not isinstance(v, str)]
        if not isinstance(name, str) or not name or bad:
            raise ConfigError(
                f"metadata {name!r} needs a name and str keys and values; not str: {bad}")
        self.add_metadata(name, data)

    def close(self, summary: Mapping[str, object] | None = None) -> None:
        """Write the ``summary`` metadata record and finish the file. Idempotent.

        ``summary`` values that are not str are stored as JSON text. The record also holds
        ``log.messages``, ``log.frames``, ``log.states``, ``log.first_ns``, ``log.last_ns``
        (log times, ns) and ``log.exit`` ("ok", or ``"error: ..."``: the exception that ended
        the ``with``, or what :meth:`fail` was given).
        """
        if self._finished:
            return
        try:
            self._close_chunk()
            record = {
                "log.messages": str(self.message_count),
                "log.frames": str(self._counts[self._ch_frames]),
                "log.states": str(self._counts[self._ch_state]),
                "log.first_ns": str(max(self._t_first, 0)),
                "log.last_ns": str(self._t_last),
                "log.exit": self._exit,
            }
            for key, value in (summary or {}).items():
                record[str(key)] = value if isinstance(value, str) else json.dumps(
                    value, default=str)
            self.add_metadata("summary", record)
        finally:
            self.finish()

    # -- helpers for the rare cases -----------------------------------------------------------

    @staticmethod
    def _check_id(can_id: int, is_extended: bool) -> None:
        if not isinstance(can_id, int) or not 0 <= can_id < (1 << (29 if is_extended else 11)):
            kind = "29" if is_extended else "11"
            raise LogFormatError(f"CAN id {can_id!r} does not fit {kind} bits")

    def _new_data_json(self, data: bytes, n: int) -> str:
        """The JSON numbers of ``data`` padded to 8 bytes (can_msgs/Frame's uint8[8]), kept
        for the next frame with the same payload (a bounded cache: cleared at 4096)."""
        a, b, c, d = _U4H(data + _PAD[n])
        pairs = self._pairs
        values = f"{pairs[a]},{pairs[b]},{pairs[c]},{pairs[d]}"
        if len(self._data_json) >= 4096:
            self._data_json.clear()
        self._data_json[bytes(data)] = values
        return values

    def _new_frame_mid(
        self, can_id: int, is_extended: bool, is_remote: bool, sender: str, n: int, key: int
    ) -> str:
        """The frame's fields between its stamp and its data, kept under ``key`` (its ID,
        length and flags) for the next frame of that sender."""
        self._check_id(can_id, is_extended)
        if not isinstance(sender, str):
            raise LogFormatError(f"frame 0x{can_id:X}: sender must be str")
        self._frame_mids_kept += 1
        if self._frame_mids_kept > 4096:  # bound the cache on a bus with many IDs
            self._frame_mids.clear()
            self._frame_mids_kept = 1
        mid = (
            f'"frame_id":{self._frame_id_json}}},"id":{can_id},'
            f'"is_rtr":{"true" if is_remote else "false"},'
            f'"is_extended":{"true" if is_extended else "false"},"is_error":false,'
            f'"sender":{json.dumps(sender)},"dlc":{n},'
        )
        self._frame_mids.setdefault(sender, {})[key] = mid
        return mid

    def _nonfinite_state(self, state6: Sequence[float], force_n: float, at_limit: bool) -> bytes:
        fields = "".join(f'"{k}":{self._float % float(v)},'
                         for k, v in zip((*STATE_NAMES, "force_n"), (*state6, force_n),
                                         strict=True) if math.isfinite(v))
        return ("{" + fields + f'"at_limit":{"true" if at_limit else "false"}}}').encode()

    def _new_signal_channel(self, topic: str, values: Mapping[str, float]) -> _SignalChannel:
        keys = tuple(values)
        if not isinstance(topic, str) or not topic or topic in (TOPIC_FRAMES, TOPIC_STATE):
            raise ConfigError(f"signal topic {topic!r} must be a name other than "
                              f"{TOPIC_FRAMES} and {TOPIC_STATE}")
        if not keys or not all(isinstance(k, str) for k in keys):
            raise ConfigError(f"signals on {topic!r} need at least one value, keyed by str")
        if self._signals_ros1 and all(_ROS1_FIELD.match(k) for k in keys):
            schema_id = self.register_schema(signal_ros1_type(topic), "ros1msg",
                                             signal_ros1_msg(topic, keys).encode())
            encoding, fmt, pack = "ros1", "", struct.Struct(f"<{len(keys)}d").pack
        else:
            schema_id = self.register_schema(
                f"dip_rig/Signals{topic}", "jsonschema",
                json.dumps(signal_schema(topic, keys)).encode())
            # json.dumps escapes the keys; "%" must be doubled for the %-template.
            encoding, pack = "json", None
            fmt = "{" + ",".join(f"{json.dumps(k).replace('%', '%%')}:{self._float}"
                                 for k in keys) + "}"
        channel_id = self.register_channel(topic, encoding, schema_id, {KIND_KEY: "signals"})
        ch = _SignalChannel(channel_id, self._idx[channel_id], keys, fmt, pack)
        self._signals[topic] = ch
        return ch
