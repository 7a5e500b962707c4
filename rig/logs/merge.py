"""Join the logs of a real-time run's sides into one log, as if one process had seen it all.

Each side logs every frame it saw: those its own nodes sent with their tx time and the bus's
rx time, the others as foreign (see rig.realtime.runner), its plant states or signals, and its
metadata. The join keeps each frame once, its sender's copy where a side sent it (the copies
share the kernel's rx time), and merges by time. Every other topic of the sides (the Foxglove
view: ``/plant/tf``, ``/plant/scene``, ``/plant/angles``, ``/log``; ``/events``; any other) is
copied message for message, on one channel per topic and schema, a message that both sides
logged (same topic, time and bytes) once.
Times are shifted onto the earliest side's clock epoch (0 when one launcher gave both sides
the same epoch); a copied message's own time stamps move with it where the rig knows them
(an event's ``t_ns``, the Foxglove messages' ``timestamp`` fields), other times inside an
event's fields stay on its side's clock. A side cut short by a SIGKILL contributes what its
log kept.

The merged log is a run log like a virtual episode's: ``config`` holds the rig, the
controller, the plant and the episode (so rig.logs.run_config rebuilds it and replay can use it),
``provenance`` is the drive side's, and every side's records are kept as ``<side>.<name>``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rig.bus.frames import FOREIGN
from rig.errors import ConfigError, LogFormatError
from rig.logs.reader import (
    ChannelInfo,
    channels,
    raw_messages,
    read_frames,
    read_metadata,
    read_topics,
)
from rig.logs.writer import TOPIC_STATE, RunLogWriter
from rig.plant_state import STATE_NAMES

#: Kinds of channel the merge writes itself (frames once, states and signals re-encoded);
#: every other channel is copied as it is.
_WRITTEN_KINDS = frozenset({"frames", "plant_state", "signals"})
_FRAME, _STATE, _SIGNALS, _COPY = range(4)  # event kinds, in their order at one instant

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class SideLog:
    """One side's log as read back: its metadata, the shift onto the merged clock, counts."""

    path: str
    side: str
    metadata: dict[str, dict[str, str]]
    shift_ns: int
    frames: int
    complete: bool  # it has a summary (the process closed its log)


def merge_logs(paths: Sequence[PathLike], out: PathLike,
               summary: Mapping[str, object] | None = None) -> list[SideLog]:
    """Write ``out`` from the side logs at ``paths``; what was read from each."""
    metas = [read_metadata(p) for p in paths]
    epochs = [int(m.get("config", {}).get("clock.epoch_monotonic_ns", "0")) for m in metas]
    base = min(epochs)
    events: list[tuple[int, int, int, tuple[Any, ...]]] = []
    sides: list[SideLog] = []
    copied: list[ChannelInfo] = []  # the channels copied as they are, in the sides' order
    for path, meta, epoch in zip(paths, metas, epochs, strict=True):
        shift = epoch - base
        n = _collect(path, len(sides), shift, events)
        copied += [info for info in channels(path).values()
                   if info.kind not in _WRITTEN_KINDS]
        side = meta.get("config", {}).get("side", os.fspath(path))
        sides.append(SideLog(os.fspath(path), side, meta, shift, n, "summary" in meta))
    events = _one_copy_of_each_frame(events)
    events.sort(key=lambda e: (e[0], e[1], e[2]))
    records = _merged_metadata(sides, base)  # sides that disagree fail before out is touched
    channel = records.get("config", {}).get("bus.channel", "can0")  # the frames' interface
    with RunLogWriter(out, state_encoding="ros1", signal_encoding="ros1",
                      frame_id=channel) as log:
        for name, record in records.items():
            log.metadata(name, record)
        ids = _copy_channels(log, copied)
        # a message as often as the side that logged it most often: both sides' copy once
        written: dict[tuple[int, int, bytes], int] = {}
        per_side: dict[tuple[int, int, int, bytes], int] = {}
        for _, kind, _, args in events:
            if kind == _FRAME:
                log.frame(*args)
            elif kind == _STATE:
                log.plant_state(*args)
            elif kind == _SIGNALS:
                log.signals(*args)
            else:
                who, info, log_time, publish_time, data = args
                key = (ids[_channel_key(info)], log_time, data)
                mine = (who, *key)
                n = per_side[mine] = per_side.get(mine, 0) + 1
                if n > written.get(key, 0):
                    written[key] = n
                    log.add_message(key[0], log_time, publish_time, data)
        log.close(summary)
    return sides


def _channel_key(info: ChannelInfo) -> tuple[Any, ...]:
    """What makes two sides' channels one: topic, encodings, schema, metadata."""
    return (info.topic, info.message_encoding, info.schema_name, info.schema_encoding,
            info.schema, tuple(sorted(info.metadata.items())))


def _copy_channels(log: RunLogWriter, infos: list[ChannelInfo]) -> dict[tuple[Any, ...], int]:
    """Register each distinct channel of ``infos`` (and its schema) on ``log``."""
    schemas: dict[tuple[str, str, bytes], int] = {}
    ids: dict[tuple[Any, ...], int] = {}
    for info in infos:
        key = _channel_key(info)
        if key in ids:
            continue
        schema = (info.schema_name, info.schema_encoding, info.schema)
        if info.schema_name and schema not in schemas:
            schemas[schema] = log.register_schema(*schema)
        ids[key] = log.register_channel(info.topic, info.message_encoding,
                                        schemas.get(schema, 0), info.metadata)
    return ids


def _shifted(info: ChannelInfo, data: bytes, shift: int) -> bytes:
    """``data`` with the time stamps the rig puts inside its JSON messages moved by
    ``shift`` ns: an event's ``t_ns``, every Foxglove ``timestamp``."""
    if not shift or info.message_encoding != "json" or info.kind not in ("events",
                                                                         "foxglove"):
        return data
    try:
        body = json.loads(data)
    except ValueError as exc:
        raise LogFormatError(f"a message on {info.topic!r} is not JSON") from exc
    if info.kind == "events" and isinstance(body.get("t_ns"), int):
        body["t_ns"] += shift
    elif info.kind == "foxglove":
        _shift_stamps(body, shift)
    return json.dumps(body, separators=(",", ":")).encode()


def _shift_stamps(value: Any, shift: int) -> None:
    if isinstance(value, list):
        for item in value:
            _shift_stamps(item, shift)
    elif isinstance(value, dict):
        stamp = value.get("timestamp")
        if isinstance(stamp, dict) and {"sec", "nsec"} <= stamp.keys():
            t = stamp["sec"] * 1_000_000_000 + stamp["nsec"] + shift
            stamp["sec"], stamp["nsec"] = divmod(t, 1_000_000_000)
        for item in value.values():
            _shift_stamps(item, shift)


def _collect(path: PathLike, side: int, shift: int,
             events: list[tuple[int, int, int, tuple[Any, ...]]]) -> int:
    """Append the log's messages to ``events`` as (t, kind, seq, args); its frame count."""
    seq = len(events)
    frames = 0
    for frame, tx, rx, sender in read_frames(path):
        seq += 1
        frames += 1
        events.append((rx + shift, _FRAME, seq, (frame, tx + shift, rx + shift, sender)))
    kinds = {topic: info.kind for topic, info in channels(path).items()}
    wanted = [t for t, kind in kinds.items() if kind in ("plant_state", "signals")]
    for topic, t, msg in read_topics(path, wanted) if wanted else ():
        seq += 1
        if topic == TOPIC_STATE:
            state = tuple(float(msg[k]) for k in STATE_NAMES)
            events.append((t + shift, _STATE, seq, (t + shift, state, float(msg["force_n"]),
                                                    bool(msg["at_limit"]))))
        else:  # signals: the frames topic is not among the wanted ones
            events.append((t + shift, _SIGNALS, seq, (topic, t + shift, msg)))
    for info, log_time, publish_time, data in raw_messages(path, _WRITTEN_KINDS):
        seq += 1
        events.append((log_time + shift, _COPY, seq, (side, info, log_time + shift,
                                                      publish_time + shift,
                                                      _shifted(info, data, shift))))
    return frames


def _one_copy_of_each_frame(events: list[tuple[int, int, int, tuple[Any, ...]]]
                            ) -> list[tuple[int, int, int, tuple[Any, ...]]]:
    """Every side logs every frame it saw; a frame's sender logged it with its tx time, the
    other side as foreign (rig.bus.frames.FOREIGN). Keep the sender's copy, and one copy of a
    frame no side sent (a real drive's, a stranger's). One frame, one kernel receive time: the
    sides' copies have the same rx on the merged clock, ID and data."""
    owned = {(e[0], *e[3][0]) for e in events if e[1] == 0 and e[3][3] != FOREIGN}
    kept, foreign = [], set()
    for e in events:
        if e[1] == 0 and e[3][3] == FOREIGN:
            key = (e[0], *e[3][0])
            if key in owned or key in foreign:
                continue
            foreign.add(key)
        kept.append(e)
    return kept


def _merged_metadata(sides: list[SideLog], base_epoch: int) -> dict[str, dict[str, str]]:
    configs = {s.side: s.metadata.get("config", {}) for s in sides}
    rigs = {c["rig"] for c in configs.values() if "rig" in c}
    if len(rigs) > 1:
        raise ConfigError("the sides ran different rig configurations: "
                          f"{', '.join(sorted(configs))} do not agree; nothing to merge")
    if not rigs:
        raise LogFormatError("no side log has a config record: these are not real-time run logs")
    merged: dict[str, str] = {}
    for config in configs.values():
        merged.update(config)
    merged.update({"side": "merged", "sides": ",".join(s.side for s in sides),
                   "clock.epoch_monotonic_ns": str(base_epoch)})
    records = {"config": merged}
    for s in sides:
        if "provenance" in s.metadata and ("provenance" not in records or "fmu_sha256"
                                           in s.metadata["provenance"]):
            records["provenance"] = s.metadata["provenance"]
        if "plant_start" in s.metadata:  # plant t = 0 (and its nodes' start) on the merged clock
            records["plant_start"] = {
                key: str(int(value) + s.shift_ns)
                for key, value in s.metadata["plant_start"].items()
                if key in ("origin_ns", "nodes_started_ns")}
        for name, record in s.metadata.items():
            records[f"{s.side}.{name}"] = record
    return records
