"""Read dip-rig run logs back: frames, topics, metadata, measured latencies, and recovery of a
log whose writer was killed or whose file was damaged.

Parsing, decompression and CRC checks are mcap's own (:class:`mcap.stream_reader.StreamReader`,
``get_chunk_data_stream``, the record classes); this module adds what a run log needs on top,
and splits a chunk into its records itself (a message is one ``struct`` call here, 15 stream
reads in mcap's ``breakup_chunk``: a logged episode's frames read in 0.36 s instead of 0.52 s).
Every reader makes one sequential pass from the start of the file and never needs the summary
or footer, so a log cut short by a SIGKILL reads up to the end of its last complete record
(chunks are written whole, so that is the last complete chunk). What tells a cut-off tail from
damage: a record longer than what is left of the file is a cut, unless the file ends with the
MCAP magic (then it is complete and the length is corrupt); a complete record that fails its
checksum (chunk CRC32 or codec checksum, data-section CRC32) or does not parse (also a record
that does not fit its chunk) is damage. Damage, a file that is not MCAP, and an MCAP file that
is not a dip-rig run log raise :class:`LogFormatError`, chained to the low-level error.
:func:`recover` instead keeps every chunk that passes its checks and drops only the damaged
ones.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Final, NamedTuple

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, get_chunk_data_stream

from rig.bus.frames import FOREIGN, Frame, TimedFrame
from rig.errors import ConfigError, LogFormatError
from rig.logs.events import TOPIC_EVENTS
from rig.logs.output_file import whole_or_absent
from rig.logs.writer import (
    KIND_KEY,
    MAGIC,
    OP_CHANNEL,
    OP_MESSAGE,
    OP_SCHEMA,
    PROFILE,
    STATE_ROS1,
    TOPIC_FRAMES,
    McapFileWriter,
)
from rig.plant_state import STATE_NAMES

PathLike = str | os.PathLike[str]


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

#: What mcap's record parsers and codecs raise on bytes that do not parse.
_PARSE_ERRORS: tuple[type[Exception], ...] = (
    McapError, struct.error, UnicodeDecodeError, ValueError, KeyError, IndexError, TypeError,
    RuntimeError,  # lz4.frame reports corrupt data as RuntimeError
    zstandard.ZstdError,
)
_CUT_ERRORS = (EndOfFile, RecordLengthLimitExceeded)
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class _IndexSkippingReader(StreamReader):
    """mcap's StreamReader, except that a message index is skipped, not parsed: the index after
    each chunk (per channel, a time and offset per message) is for readers that seek, and a
    pass in file order never needs it; parsed (two stream reads an entry) it was a third of
    reading a logged episode's frames back (0.05 of 0.17 s)."""

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode == Opcode.MESSAGE_INDEX:
            if len(self._stream.read(length)) < length:  # (read: into the section's CRC)
                raise EndOfFile()  # cut short, as the parser would have found
            return _SKIPPED_INDEX  # yielded: the pass knows where each record ends
        return super()._read_record(opcode, length)


_SKIPPED_INDEX: Final = object()


class _Scan:
    """One pass over a log in file order, on mcap's :class:`StreamReader`, yielding channels,
    messages and metadata.

    After the pass: ``complete`` (the data section ended properly), ``end`` (offset just past
    the last complete data record), ``size``, ``chunks`` (chunks read whole and valid).

    ``salvage`` (for :func:`recover`): a chunk that fails its CRC, its codec's checksum or
    does not parse is skipped (``lost_chunks``, ``lost_bytes``) instead of raising, and so is
    a record whose length is damaged, when the file's summary still says where the next
    chunk or metadata record starts. The data-section CRC is then not checked: a skipped
    chunk fails it anyway.
    """

    def __init__(self, path: PathLike, *, messages: bool = True, salvage: bool = False) -> None:
        self.path = os.fspath(path)
        self.messages = messages
        self.salvage = salvage
        self.complete = False
        self.end = 0
        self.size = 0
        self.chunks = 0
        self.lost_chunks = 0
        self.lost_bytes = 0
        self.channels: dict[int, ChannelInfo] = {}
        self._schemas: dict[int, _Schema] = {}
        self.schemas_by_channel: dict[int, _Schema] = {}
        self._chunk_starts: list[int] | None = None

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
            f.seek(0)
            yield from self._records(f)

    def _stream(self, f: IO[bytes], *, at_start: bool) -> Iterator[Any]:
        reader = _IndexSkippingReader(f, skip_magic=not at_start, emit_chunks=True,
                              validate_crcs=at_start and not self.salvage,
                              record_size_limit=max(self.size, 1))
        return iter(reader.records)

    def _records(self, f: IO[bytes]) -> Iterator[_Event]:
        records = self._stream(f, at_start=True)
        first = True
        self.end = 8
        while True:
            try:
                rec = next(records)
            except StopIteration:
                self.complete = True
                return
            except _CUT_ERRORS as exc:
                if self._resync(f, records_from=self.end):
                    records = self._stream(f, at_start=False)
                    continue
                self._cut(f, self.end, exc)
                return
            except CRCValidationError as exc:
                raise self._fail("corrupt: data section CRC32 does not match", self.end,
                                 exc) from exc
            except _PARSE_ERRORS as exc:
                if self._resync(f, records_from=self.end):
                    records = self._stream(f, at_start=False)
                    continue
                raise self._fail("corrupt record", self.end, exc) from exc
            start, self.end = self.end, f.tell()
            if first:
                self._header(rec, start)
                first = False
            elif isinstance(rec, DataEnd | Footer):  # the summary repeats what came before
                self.complete = True
                return
            else:
                try:
                    yield from self._record(rec, start)
                except LogFormatError:
                    raise
                except _PARSE_ERRORS as exc:
                    raise self._fail(f"corrupt record ({type(rec).__name__})", start,
                                     exc) from exc

    def _resync(self, f: IO[bytes], records_from: int) -> bool:
        """Salvage: seek to the first record the summary names after ``records_from``."""
        if not self.salvage:
            return False
        if self._chunk_starts is None:
            self._chunk_starts = _summary_record_starts(self.path)
        later = [at for at in self._chunk_starts if at > records_from]
        if not later:
            return False
        self.lost_chunks += 1
        self.lost_bytes += later[0] - records_from
        self.end = later[0]
        f.seek(later[0])
        return True

    def _cut(self, f: IO[bytes], pos: int, exc: BaseException) -> None:
        if self.size >= 16:
            f.seek(self.size - 8)
            if f.read(8) == MAGIC:  # a finished file cannot have a cut-off record
                raise self._fail("corrupt: a record runs past the end of a finished file",
                                 pos, exc)
        if pos <= 8:
            raise self._fail("the file ends before its MCAP header is complete", pos, exc)
        self.complete = False

    def _header(self, rec: Any, at: int) -> None:
        if not isinstance(rec, Header):
            raise self._fail(
                f"corrupt: the first record is a {type(rec).__name__}, not a header", at)
        if rec.profile != PROFILE:
            raise LogFormatError(
                f"{self.path}: an MCAP file, but not a dip-rig run log "
                f"(profile {rec.profile!r}, not {PROFILE!r})")

    def _record(self, rec: Any, at: int) -> Iterator[_Event]:
        if isinstance(rec, Chunk):
            if not self.messages:
                self.chunks += 1
                return
            try:
                inner = list(self._chunk_records(rec))
            except _PARSE_ERRORS as exc:
                if not self.salvage:
                    raise self._fail("corrupt chunk (CRC, checksum or records)", at,
                                     exc) from exc
                self.lost_chunks += 1
                self.lost_bytes += self.end - at
                return
            self.chunks += 1
            for r in inner:
                if isinstance(r, _Message):
                    yield self._known(r)
                else:
                    yield from self._record(r, at)
        elif isinstance(rec, Message):
            if self.messages:
                yield self._known(_Message(rec.channel_id, rec.sequence, rec.log_time,
                                           rec.publish_time, bytes(rec.data)))
        elif isinstance(rec, Schema):
            self._schemas[rec.id] = _Schema(rec.id, rec.name, rec.encoding, bytes(rec.data))
        elif isinstance(rec, Channel):
            yield self._channel(rec)
        elif isinstance(rec, Metadata):
            yield _Metadata(rec.name, dict(rec.metadata))
        # indexes, statistics, attachments: nothing a reader here needs

    def _known(self, msg: _Message) -> _Message:
        """``msg``, whose channel must come before it (a ValueError: damage)."""
        if msg.channel_id not in self.channels:
            raise ValueError(f"a message on channel {msg.channel_id}, never defined")
        return msg

    def _chunk_records(self, rec: Chunk) -> Iterator[_Message | Schema | Channel]:
        """A chunk's messages (as :class:`_Message`), schemas and channels, in order,
        decompressed and CRC-checked by mcap; a parse error (struct.error, ValueError, mcap's)
        on a record that does not fit its chunk."""
        stream, size = get_chunk_data_stream(rec, validate_crc=True)
        data = stream.read(size)
        pos = 0
        while pos < size:
            op, length = _RECORD_HEAD.unpack_from(data, pos)
            body, pos = pos + 9, pos + 9 + length
            if pos > size:
                raise ValueError(f"a record of {length} bytes runs past its chunk's end")
            if op == OP_MESSAGE:
                if length < _MESSAGE_HEAD.size:
                    raise ValueError(f"a message record of {length} bytes")
                channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
                yield _Message(channel_id, sequence, log_time, publish_time,
                               data[body + _MESSAGE_HEAD.size:pos])
            elif op == OP_CHANNEL or op == OP_SCHEMA:  # few: mcap's parsers
                record = ReadDataStream(io.BytesIO(data[body:pos]))
                yield Channel.read(record) if op == OP_CHANNEL else Schema.read(record)
            # other records in a chunk: nothing a reader here needs (as mcap skips them)

    def _channel(self, rec: Channel) -> ChannelInfo:
        schema = self._schemas.get(rec.schema_id, _Schema(0, "", "", b""))
        if rec.schema_id and rec.schema_id not in self._schemas:
            raise ValueError(f"channel {rec.topic!r} refers to schema {rec.schema_id}, "
                             "never defined")
        info = ChannelInfo(rec.id, rec.topic, rec.message_encoding, schema.name,
                           schema.encoding, schema.data, dict(rec.metadata))
        self.channels[rec.id] = info
        self.schemas_by_channel[rec.id] = schema
        return info


def _summary_record_starts(path: str) -> list[int]:
    """Where the data section's chunks, metadata records and data-end record start, from the
    footer and summary of a finished file ([] without them): where a salvaging scan can pick
    up again after a record whose length is damaged."""
    try:
        with open(path, "rb") as f:
            summary = SeekingReader(f, validate_crcs=True).get_summary()
            f.seek(-(_FOOTER_RECORD + len(MAGIC)), os.SEEK_END)
            op, _, summary_start = struct.unpack("<BQQ", f.read(17))
    except (*_PARSE_ERRORS, OSError):  # type: ignore[misc]  # no footer, or too short
        return []
    if summary is None or op != 0x02:
        return []
    starts = [index.chunk_start_offset for index in summary.chunk_indexes]
    starts += [index.offset for index in summary.metadata_indexes]
    if summary_start > _DATA_END_RECORD:
        starts.append(summary_start - _DATA_END_RECORD)
    return sorted(starts)


_FOOTER_RECORD = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, CRC
_DATA_END_RECORD = 1 + 8 + 4  # opcode, length, data section CRC


def _require_frames(scan: _Scan) -> int:
    for info in scan.channels.values():
        if info.topic == TOPIC_FRAMES:
            return info.channel_id
    raise LogFormatError(f"{scan.path}: no {TOPIC_FRAMES} channel, not a dip-rig run log")


def signal_keys(info: ChannelInfo) -> tuple[str, ...]:
    """The keys of a signal (or JSON plant-state) topic in the order the writer put them, from
    its schema: a JSON schema's properties, or a ROS 1 definition's float64 fields."""
    try:
        if info.schema_encoding == "ros1msg":
            lines = [line.split("#", 1)[0].split() for line in info.schema.decode().splitlines()]
            fields = [f for f in lines if f]
            if not fields or any(len(f) != 2 or f[0] != "float64" for f in fields):
                raise ValueError("a signal topic's ROS 1 fields are float64 alone")
            return tuple(f[1] for f in fields)
        return tuple(str(k) for k in json.loads(info.schema)["properties"])
    except (ValueError, KeyError, TypeError) as exc:
        raise LogFormatError(f"topic {info.topic!r} has no usable schema "
                             f"({info.schema_encoding or 'none'}): {exc}") from exc


def _keys(scan: _Scan, info: ChannelInfo) -> tuple[str, ...]:
    try:
        return signal_keys(info)
    except LogFormatError as exc:
        raise LogFormatError(f"{scan.path}: {exc}") from exc


def _decoder(scan: _Scan, info: ChannelInfo) -> Any:
    if info.message_encoding == "json" and info.kind in ("plant_state", "signals"):
        # The writer leaves non-finite numbers out (JSON has none): give them back as NaN.
        keys = _keys(scan, info)
        return lambda data: {k: math.nan for k in keys} | json.loads(data)
    if info.message_encoding == "json":
        return json.loads
    if info.message_encoding == "ros1" and info.kind == "plant_state":
        keys = (*STATE_NAMES, "force_n", "at_limit")
        return lambda data: dict(zip(keys, STATE_ROS1.unpack(data), strict=True))
    if info.message_encoding == "ros1" and info.kind == "signals":
        keys = _keys(scan, info)
        unpack = struct.Struct(f"<{len(keys)}d").unpack
        return lambda data: dict(zip(keys, unpack(data), strict=True))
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
                d = _decode(scan, _json_object, ev, TOPIC_FRAMES)
                if not isinstance(d, dict):
                    raise LogFormatError(f"{scan.path}: frame {ev.sequence} is not an object")
                yield d
        elif isinstance(ev, ChannelInfo) and ev.topic == TOPIC_FRAMES:
            frames_id = ev.channel_id
    _require_frames(scan)


#: json's own C scanner: what json.loads runs, without its per-call work (the encoding of
#: bytes guessed, whitespace matched by regex), 0.8x the time of a log's frames
_SCAN_JSON: Final[Callable[[str, int], tuple[Any, int]]] = \
    json.JSONDecoder().scan_once  # type: ignore[attr-defined]  # (set in its __init__)


def _json_object(data: bytes) -> Any:
    """``json.loads(data)`` for UTF-8 ``data``, the same value and the same errors."""
    text = data.decode()
    try:
        value, end = _SCAN_JSON(text, 0)
    except StopIteration:  # no value at 0 (maybe whitespace first): json.loads says
        return json.loads(text)
    return value if end == len(text) else json.loads(text)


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


def read_events(path: PathLike) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(t_ns, event)`` of the log's ``/events`` (rig.logs.events), in the order logged; none
    when the run logged no event (the channel is made on the first)."""
    if TOPIC_EVENTS in channels(path):
        yield from read_topic(path, TOPIC_EVENTS)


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
            decoders[ev.channel_id] = (ev.topic, _decoder(scan, ev))
    _require_frames(scan)
    missing = (wanted or set()) - {info.topic for info in scan.channels.values()}
    if missing:
        have = sorted(info.topic for info in scan.channels.values())
        raise LogFormatError(f"{scan.path} has no topic {sorted(missing)}; it has {have}")


def raw_messages(path: PathLike, skip_kinds: frozenset[str] = frozenset()
                 ) -> Iterator[tuple[ChannelInfo, int, int, bytes]]:
    """``(channel, log_time_ns, publish_time_ns, data)`` of every message, undecoded, in the
    order logged, but those on channels whose kind is in ``skip_kinds``."""
    scan = _Scan(path)
    for ev in scan:
        if isinstance(ev, _Message):
            info = scan.channels[ev.channel_id]
            if info.kind not in skip_kinds:
                yield info, ev.log_time, ev.publish_time, ev.data
    _require_frames(scan)


def check_log(path: PathLike) -> None:
    """Raise :class:`LogFormatError` unless ``path`` begins as a dip-rig run log does (MCAP
    magic, a header with the dip-rig profile); reads only the first records."""
    for _ in _Scan(path, messages=False):
        return


def _records_outside_messages(path: PathLike) -> tuple[_Scan, list[_Metadata]]:
    """A pass for channels and metadata. The rig's writer puts channels outside chunks, where
    a pass that skips the chunks finds them; other writers (mcap's own, when a log was
    edited) put them into the chunk before their first message: then the chunks are read."""
    scan = _Scan(path, messages=False)
    records = [ev for ev in scan if isinstance(ev, _Metadata)]
    if scan.chunks and not any(i.topic == TOPIC_FRAMES for i in scan.channels.values()):
        scan = _Scan(path)
        records = [ev for ev in scan if isinstance(ev, _Metadata)]
    _require_frames(scan)
    return scan, records


def channels(path: PathLike) -> dict[str, ChannelInfo]:
    """Every channel of the log by topic, with its schema and kind."""
    scan, _ = _records_outside_messages(path)
    return {info.topic: info for info in scan.channels.values()}


def read_metadata(path: PathLike) -> dict[str, dict[str, str]]:
    """The metadata records by name (a later record of the same name wins)."""
    _, records = _records_outside_messages(path)
    return {ev.name: ev.data for ev in records}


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
            if not d.get("is_error") and d.get("sender") != FOREIGN  # no tx time known
            and (can_id is None or d["id"] == can_id)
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
    bytes_lost: int  # source bytes after that (the cut-off chunk) and in damaged chunks
    chunks_lost: int = 0  # damaged chunks (CRC, codec checksum, parse) left out


def recover(src: PathLike, dst: PathLike) -> RecoveryReport:
    """Write ``dst``, a complete and indexed log with everything readable in ``src`` (a log
    whose writer was killed, a damaged file, or any dip-rig log), plus a ``recovery`` metadata
    record.

    A damaged chunk (one flipped bit fails its CRC32 or its codec's checksum) loses that chunk
    alone: every other chunk is kept. Channel, schema ids and message sequence numbers and
    times are kept as they were.
    """
    if Path(src).resolve() == Path(dst).resolve():
        raise ConfigError(f"recover needs a destination other than its source {src}")
    scan = _Scan(src, salvage=True)
    with whole_or_absent(dst) as partial:
        out = McapFileWriter(partial, profile=PROFILE)
        try:
            messages, frames, metadata = _copy(scan, out)
            _require_frames(scan)
            report = RecoveryReport(
                source=os.fspath(src), destination=os.fspath(dst),
                source_complete=scan.complete, messages=messages, frames=frames,
                chunks=scan.chunks, metadata_records=metadata,
                bytes_kept=scan.end - scan.lost_bytes,
                bytes_lost=(scan.size - scan.end if not scan.complete else 0) + scan.lost_bytes,
                chunks_lost=scan.lost_chunks,
            )
            out.add_metadata("recovery", {
                "source": report.source,
                "source_complete": str(report.source_complete).lower(),
                "messages": str(messages),
                "bytes_kept": str(report.bytes_kept),
                "bytes_lost": str(report.bytes_lost),
                "chunks": str(report.chunks),
                "chunks_lost": str(report.chunks_lost),
            })
            out.finish()
        except BaseException:
            with contextlib.suppress(Exception):  # closes the file; the partial one goes
                out.finish()
            raise
    return report


def _copy(scan: _Scan, out: McapFileWriter) -> tuple[int, int, int]:
    """Everything ``scan`` reads, into ``out``, ids kept; (messages, frames, metadata)."""
    messages = frames = metadata = 0
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    frames_src = -1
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
    return messages, frames, metadata
