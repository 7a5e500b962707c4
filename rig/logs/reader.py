"""Read dip-rig run logs back: frames, topics, metadata, measured latencies, and recovery of a
log whose writer was killed.

Every reader here makes one sequential pass from the start of the file and never needs the
summary or footer, so a log cut short by a SIGKILL reads up to the end of its last complete
record (chunks are written whole, so that is the last complete chunk). What tells a cut-off
tail from damage: a record longer than what is left of the file is a cut, unless the file ends
with the MCAP magic (then it is complete and the length is corrupt); a complete record that
fails its checksum (chunk codec or CRC32, data-section CRC32) or does not parse is damage.
Damage, a file that is not MCAP, and an MCAP file that is not a dip-rig run log raise
:class:`LogFormatError`, chained to the low-level error.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NamedTuple

from rig.bus.frames import Frame, TimedFrame
from rig.errors import ConfigError, LogFormatError
from rig.logs.writer import (
    KIND_KEY,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    PROFILE,
    STATE_FIELDS,
    STATE_ROS1,
    TOPIC_FRAMES,
    McapFileWriter,
)

PathLike = str | os.PathLike[str]

_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
#: Opcodes of the MCAP spec that a reader may skip; 0x80-0xFF are private records (skipped too).
_SKIPPED = frozenset({0x07, 0x08, 0x09, 0x0A, 0x0B, 0x0D, 0x0E})


class ChannelInfo(NamedTuple):
    """A channel of a log and its schema."""

    channel_id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes
    metadata: dict[str, str]

    @property
    def kind(self) -> str:
        """What the channel carries: "frames", "plant_state", "signals" (or "")."""
        return self.metadata.get(KIND_KEY, "")


class _Message(NamedTuple):
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


class _Metadata(NamedTuple):
    name: str
    data: dict[str, str]


class _Schema(NamedTuple):
    schema_id: int
    name: str
    encoding: str
    data: bytes


_Event = ChannelInfo | _Message | _Metadata


class _Parse:
    """Fields of one record body, read in order; struct.error when they run past its end."""

    __slots__ = ("at", "buf")

    def __init__(self, buf: bytes) -> None:
        self.buf = buf
        self.at = 0

    def u16(self) -> int:
        (v,) = _U16.unpack_from(self.buf, self.at)
        self.at += 2
        return int(v)

    def u32(self) -> int:
        (v,) = _U32.unpack_from(self.buf, self.at)
        self.at += 4
        return int(v)

    def u64(self) -> int:
        (v,) = _U64.unpack_from(self.buf, self.at)
        self.at += 8
        return int(v)

    def raw(self, n: int) -> bytes:
        if self.at + n > len(self.buf):
            raise struct.error(f"a field of {n} bytes runs past the end of its record")
        out = self.buf[self.at:self.at + n]
        self.at += n
        return out

    def string(self) -> str:
        return self.raw(self.u32()).decode()

    def str_map(self) -> dict[str, str]:
        length = self.u32()
        end = self.at + length
        out: dict[str, str] = {}
        while self.at < end:
            key = self.string()
            out[key] = self.string()
        if self.at != end:
            raise struct.error("a map runs past its declared length")
        return out


def _parse_errors() -> tuple[type[Exception], ...]:
    errors: list[type[Exception]] = [struct.error, UnicodeDecodeError, ValueError, KeyError,
                                     IndexError, TypeError]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - mcap depends on zstandard
        pass
    errors.append(RuntimeError)  # lz4.frame reports corrupt data as RuntimeError
    return tuple(errors)


_PARSE_ERRORS = _parse_errors()


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(data))
    raise ValueError(f"unsupported chunk compression {compression!r}")


class _Scan:
    """One pass over a log in file order, yielding channels, messages and metadata.

    After the pass: ``complete`` (the data section ended properly), ``end`` (offset just past
    the last complete data record), ``size`` and ``chunks`` (complete chunks read).
    """

    def __init__(self, path: PathLike, *, messages: bool = True) -> None:
        self.path = os.fspath(path)
        self.messages = messages
        self.complete = False
        self.end = 0
        self.size = 0
        self.chunks = 0
        self.channels: dict[int, ChannelInfo] = {}
        self._schemas: dict[int, _Schema] = {}
        self.schemas_by_channel: dict[int, _Schema] = {}

    def _fail(self, what: str, at: int, exc: BaseException | None = None) -> LogFormatError:
        detail = f": {exc}" if exc is not None else ""
        return LogFormatError(f"{self.path}: {what} at byte {at}{detail}")

    def __iter__(self) -> Iterator[_Event]:
        with open(self.path, "rb") as f:
            self.size = os.fstat(f.fileno()).st_size
            magic = f.read(8)
            if magic != MAGIC:
                raise LogFormatError(
                    f"{self.path}: not an MCAP file (it starts with {magic!r}, not {MAGIC!r})")
            yield from self._records(f, zlib.crc32(magic))

    def _records(self, f: IO[bytes], crc: int) -> Iterator[_Event]:
        pos = 8
        first = True
        while True:
            head = f.read(9)
            if len(head) < 9:
                self._cut(f, pos, "the file ends inside a record header")
                return
            op, length = _HEAD.unpack(head)
            if length > self.size - pos - 9:
                self._cut(f, pos, f"a record (opcode 0x{op:02X}) claims {length} bytes")
                return
            body = f.read(length)
            start, pos = pos, pos + 9 + length
            if first:
                self._header(op, body, start)
                first = False
            elif op == OP_DATA_END or op == OP_FOOTER:
                self._data_end(op, body, crc, start)
                self.end = start
                return
            elif op >= 0x80 or op in _SKIPPED:
                pass
            else:
                try:
                    yield from self._record(op, body)
                except LogFormatError:
                    raise
                except _PARSE_ERRORS as exc:
                    raise self._fail(f"corrupt record (opcode 0x{op:02X})", start, exc) from exc
            crc = zlib.crc32(body, zlib.crc32(head, crc))
            self.end = pos

    def _cut(self, f: IO[bytes], pos: int, what: str) -> None:
        if self.size >= 16:
            f.seek(self.size - 8)
            if f.read(8) == MAGIC:  # a finished file cannot have a cut-off record
                raise self._fail(f"corrupt: {what}, past the end of a finished file", pos)
        if self.end == 0:
            raise self._fail("the file ends before its MCAP header is complete", pos)
        self.complete = False

    def _header(self, op: int, body: bytes, at: int) -> None:
        if op != OP_HEADER:
            raise self._fail(f"corrupt: the first record has opcode 0x{op:02X}, not a header", at)
        try:
            profile = _Parse(body).string()
        except _PARSE_ERRORS as exc:
            raise self._fail("corrupt MCAP header", at, exc) from exc
        if profile != PROFILE:
            raise LogFormatError(
                f"{self.path}: an MCAP file, but not a dip-rig run log "
                f"(profile {profile!r}, not {PROFILE!r})")

    def _data_end(self, op: int, body: bytes, crc: int, at: int) -> None:
        if op == OP_DATA_END:
            try:
                (expected,) = _U32.unpack_from(body)
            except struct.error as exc:
                raise self._fail("corrupt data-end record", at, exc) from exc
            if expected and expected != crc:
                raise self._fail(
                    f"corrupt: data section CRC32 is 0x{crc:08X}, the file says "
                    f"0x{expected:08X}", at)
        self.complete = True

    def _record(self, op: int, body: bytes) -> Iterator[_Event]:
        if op == OP_CHUNK:
            self.chunks += 1
            if self.messages:
                yield from self._chunk(body)
        elif op == OP_MESSAGE:
            if self.messages:
                yield self._message(body)
        elif op == OP_SCHEMA:
            self._schema(body)
        elif op == OP_CHANNEL:
            yield self._channel(body)
        elif op == OP_METADATA:
            p = _Parse(body)
            yield _Metadata(p.string(), p.str_map())
        else:
            raise ValueError(f"opcode 0x{op:02X} is not an MCAP record of the data section")

    def _schema(self, body: bytes) -> None:
        p = _Parse(body)
        schema_id = p.u16()
        name = p.string()
        encoding = p.string()
        self._schemas[schema_id] = _Schema(schema_id, name, encoding, p.raw(p.u32()))

    def _channel(self, body: bytes) -> ChannelInfo:
        p = _Parse(body)
        channel_id = p.u16()
        schema_id = p.u16()
        topic = p.string()
        encoding = p.string()
        metadata = p.str_map()
        schema = self._schemas.get(schema_id, _Schema(0, "", "", b""))
        if schema_id and schema_id not in self._schemas:
            raise ValueError(f"channel {topic!r} refers to schema {schema_id}, never defined")
        info = ChannelInfo(channel_id, topic, encoding, schema.name, schema.encoding,
                           schema.data, metadata)
        self.channels[channel_id] = info
        self.schemas_by_channel[channel_id] = schema
        return info

    def _message(self, body: bytes) -> _Message:
        channel_id, sequence, log_time, publish_time = _MSG.unpack_from(body)
        if channel_id not in self.channels:
            raise ValueError(f"a message on channel {channel_id}, never defined")
        return _Message(channel_id, sequence, log_time, publish_time, body[22:])

    def _chunk(self, body: bytes) -> Iterator[_Event]:
        p = _Parse(body)
        p.u64()
        p.u64()
        size = p.u64()
        crc = p.u32()
        compression = p.string()
        data = _decompress(compression, p.raw(p.u64()), size)
        if len(data) != size:
            raise ValueError(f"chunk holds {len(data)} bytes, its header says {size}")
        if crc and zlib.crc32(data) != crc:
            raise ValueError("chunk CRC32 mismatch")
        at = 0
        while at < size:
            op, length = _HEAD.unpack_from(data, at)
            rec = data[at + 9:at + 9 + length]
            if len(rec) != length:
                raise ValueError("a record runs past the end of its chunk")
            if op == OP_MESSAGE:
                yield self._message(rec)
            elif op == OP_SCHEMA:
                self._schema(rec)
            elif op == OP_CHANNEL:
                yield self._channel(rec)
            at += 9 + length


def _require_frames(scan: _Scan) -> int:
    for info in scan.channels.values():
        if info.topic == TOPIC_FRAMES:
            return info.channel_id
    raise LogFormatError(f"{scan.path}: no {TOPIC_FRAMES} channel, not a dip-rig run log")


def _decoder(scan: _Scan, info: ChannelInfo) -> Any:
    if info.message_encoding == "json" and info.kind in ("plant_state", "signals"):
        # The writer leaves non-finite numbers out (JSON has none): give them back as NaN.
        keys = tuple(json.loads(info.schema)["properties"])
        return lambda data: {k: math.nan for k in keys} | json.loads(data)
    if info.message_encoding == "json":
        return json.loads
    if info.message_encoding == "ros1" and info.kind == "plant_state":
        keys = (*STATE_FIELDS, "force_n", "at_limit")
        return lambda data: dict(zip(keys, STATE_ROS1.unpack(data), strict=True))
    raise LogFormatError(
        f"{scan.path}: topic {info.topic!r} has message encoding {info.message_encoding!r}, "
        "which this reader does not decode")


def _decode(scan: _Scan, decode: Any, msg: _Message, topic: str) -> Any:
    try:
        return decode(msg.data)
    except _PARSE_ERRORS as exc:
        raise LogFormatError(
            f"{scan.path}: message {msg.sequence} on {topic!r} does not decode: {exc}") from exc


def _timed_frame(d: dict[str, Any]) -> TimedFrame:
    remote = bool(d["is_rtr"])
    data = b"" if remote else bytes(d["data"][: d["dlc"]])
    return TimedFrame(Frame(int(d["id"]), data, bool(d["is_extended"]), remote),
                      int(d["tx_ns"]), int(d["rx_ns"]), str(d["sender"]))


def _frame_dicts(path: PathLike) -> Iterator[dict[str, Any]]:
    scan = _Scan(path)
    frames_id = -1
    for ev in scan:
        if isinstance(ev, _Message):
            if ev.channel_id == frames_id:
                d = _decode(scan, json.loads, ev, TOPIC_FRAMES)
                if not isinstance(d, dict):
                    raise LogFormatError(f"{scan.path}: frame {ev.sequence} is not an object")
                yield d
        elif isinstance(ev, ChannelInfo) and ev.topic == TOPIC_FRAMES:
            frames_id = ev.channel_id
    _require_frames(scan)


def read_frames(path: PathLike) -> Iterator[TimedFrame]:
    """The frames of ``/can/frames`` in the order they were logged (times in ns).

    Error frames (only python-can loggers write them) are skipped: :class:`Frame` cannot carry
    the flag; :class:`rig.logs.can_plugin.McapReader` returns them.
    """
    for d in _frame_dicts(path):
        if d.get("is_error"):
            continue
        try:
            yield _timed_frame(d)
        except (KeyError, TypeError, ValueError) as exc:
            raise LogFormatError(f"{os.fspath(path)}: a frame lacks a field: {exc}") from exc


def read_topic(path: PathLike, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(log_time_ns, message)`` of every message on ``topic``, in the order logged."""
    for _, t_ns, msg in read_topics(path, [topic]):
        yield t_ns, msg


def read_topics(
    path: PathLike, topics: list[str] | None = None
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """``(topic, log_time_ns, message)`` for the given topics (all when None), in log order.

    Raises :class:`LogFormatError` at the end if a named topic is not in the log.
    """
    scan = _Scan(path)
    wanted = None if topics is None else set(topics)
    decoders: dict[int, tuple[str, Any]] = {}
    for ev in scan:
        if isinstance(ev, _Message):
            entry = decoders.get(ev.channel_id)
            if entry is not None:
                yield entry[0], ev.log_time, _decode(scan, entry[1], ev, entry[0])
        elif isinstance(ev, ChannelInfo) and (wanted is None or ev.topic in wanted):
            try:
                decoders[ev.channel_id] = (ev.topic, _decoder(scan, ev))
            except (ValueError, KeyError, TypeError) as exc:
                if isinstance(exc, LogFormatError):
                    raise
                raise LogFormatError(
                    f"{scan.path}: topic {ev.topic!r} has an unusable JSON schema") from exc
    _require_frames(scan)
    missing = (wanted or set()) - {info.topic for info in scan.channels.values()}
    if missing:
        have = sorted(info.topic for info in scan.channels.values())
        raise LogFormatError(f"{scan.path} has no topic {sorted(missing)}; it has {have}")


def check_log(path: PathLike) -> None:
    """Raise :class:`LogFormatError` unless ``path`` begins as a dip-rig run log does (MCAP
    magic, a header with the dip-rig profile); reads only the first records."""
    for _ in _Scan(path, messages=False):
        return


def channels(path: PathLike) -> dict[str, ChannelInfo]:
    """Every channel of the log by topic, with its schema and kind."""
    scan = _Scan(path, messages=False)
    for _ in scan:
        pass
    _require_frames(scan)
    return {info.topic: info for info in scan.channels.values()}


def read_metadata(path: PathLike) -> dict[str, dict[str, str]]:
    """The metadata records by name (a later record of the same name wins)."""
    scan = _Scan(path, messages=False)
    out = {ev.name: ev.data for ev in scan if isinstance(ev, _Metadata)}
    _require_frames(scan)
    return out


def topics(path: PathLike) -> dict[str, int]:
    """Message count of every topic (channels without messages count 0)."""
    scan = _Scan(path)
    counts: dict[int, int] = {}
    for ev in scan:
        if isinstance(ev, _Message):
            counts[ev.channel_id] = counts.get(ev.channel_id, 0) + 1
    _require_frames(scan)
    out: dict[str, int] = {}
    for channel_id, info in scan.channels.items():
        out[info.topic] = out.get(info.topic, 0) + counts.get(channel_id, 0)
    return out


def frame_latencies_ns(path: PathLike, can_id: int | None = None) -> list[int]:
    """rx_ns - tx_ns of each logged frame (of ``can_id`` only, if given): the delay the bus
    really had, from the log rather than from the configuration."""
    try:
        return [
            int(d["rx_ns"]) - int(d["tx_ns"])
            for d in _frame_dicts(path)
            if not d.get("is_error") and (can_id is None or d["id"] == can_id)
        ]
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, LogFormatError):
            raise
        raise LogFormatError(f"{os.fspath(path)}: a frame lacks a field: {exc}") from exc


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` kept; sizes in bytes."""

    source: str
    destination: str
    source_complete: bool  # the source was already a finished log
    messages: int
    frames: int
    chunks: int
    metadata_records: int
    bytes_kept: int  # source bytes up to the end of its last complete record
    bytes_lost: int  # source bytes after that: the cut-off chunk


def recover(src: PathLike, dst: PathLike) -> RecoveryReport:
    """Write ``dst``, a complete and indexed log with everything readable in ``src`` (a log
    whose writer was killed, or any dip-rig log), plus a ``recovery`` metadata record.

    Channel, schema ids and message sequence numbers and times are kept as they were.
    """
    if Path(src).resolve() == Path(dst).resolve():
        raise ConfigError(f"recover needs a destination other than its source {src}")
    scan = _Scan(src)
    out = McapFileWriter(dst, profile=PROFILE)
    messages = frames = metadata = 0
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    frames_src = -1
    try:
        for ev in scan:
            if isinstance(ev, _Message):
                out.add_message(channel_ids[ev.channel_id], ev.log_time, ev.publish_time,
                                ev.data, ev.sequence)
                messages += 1
                frames += ev.channel_id == frames_src
            elif isinstance(ev, ChannelInfo):
                schema = scan.schemas_by_channel[ev.channel_id]
                if schema.schema_id and schema.schema_id not in schema_ids:
                    schema_ids[schema.schema_id] = out.register_schema(
                        schema.name, schema.encoding, schema.data)
                channel_ids[ev.channel_id] = out.register_channel(
                    ev.topic, ev.message_encoding, schema_ids.get(schema.schema_id, 0),
                    ev.metadata)
                if ev.topic == TOPIC_FRAMES:
                    frames_src = ev.channel_id
            else:
                out.add_metadata(ev.name, ev.data)
                metadata += 1
        _require_frames(scan)
        report = RecoveryReport(
            source=os.fspath(src), destination=os.fspath(dst), source_complete=scan.complete,
            messages=messages, frames=frames, chunks=scan.chunks, metadata_records=metadata,
            bytes_kept=scan.end, bytes_lost=scan.size - scan.end if not scan.complete else 0,
        )
        out.add_metadata("recovery", {
            "source": report.source,
            "source_complete": str(report.source_complete).lower(),
            "messages": str(messages),
            "bytes_kept": str(report.bytes_kept),
            "bytes_lost": str(report.bytes_lost),
        })
        out.finish()
    except BaseException:
        with contextlib.suppress(Exception):
            out.finish()
        Path(dst).unlink(missing_ok=True)
        raise
    return report
