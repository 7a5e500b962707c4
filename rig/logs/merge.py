"""Join the logs of a real-time run's sides into one log, as if one process had seen it all.

Each side logs every frame it saw: those its own nodes sent with their tx time and the bus's
rx time, the others as foreign (see rig.realtime.runner), its plant states or signals, its
events (rig.logs.events: rejected frames, safe stops, injected faults) and its metadata. The
join keeps each frame once, its sender's copy where a side sent it (the copies share the
kernel's rx time), every event of every side, and merges by time.
Times are shifted onto the earliest side's clock epoch (0 when one launcher gave both sides
the same epoch). A side cut short by a SIGKILL contributes what its log kept.

The merged log is a run log like a virtual episode's: ``config`` holds the rig, the
controller, the plant and the episode (so rig.logs.run_config rebuilds it and replay can use it),
``provenance`` is the drive side's, and every side's records are kept as ``<side>.<name>``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rig.bus.frames import FOREIGN
from rig.errors import ConfigError, LogFormatError
from rig.logs.events import TOPIC_EVENTS, EventLog
from rig.logs.reader import channels, read_frames, read_metadata, read_topics
from rig.logs.writer import STATE_FIELDS, TOPIC_STATE, RunLogWriter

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
    sides = []
    for path, meta, epoch in zip(paths, metas, epochs, strict=True):
        shift = epoch - base
        n = _collect(path, shift, events)
        side = meta.get("config", {}).get("side", os.fspath(path))
        sides.append(SideLog(os.fspath(path), side, meta, shift, n, "summary" in meta))
    events = _one_copy_of_each_frame(events)
    events.sort(key=lambda e: (e[0], e[1], e[2]))
    records = _merged_metadata(sides, base)  # sides that disagree fail before out is touched
    channel = records.get("config", {}).get("bus.channel", "can0")  # the frames' interface
    with RunLogWriter(out, state_encoding="ros1", frame_id=channel) as log:
        for name, record in records.items():
            log.metadata(name, record)
        event_log = EventLog(log)
        for _, kind, _, args in events:
            if kind == 0:
                log.frame(*args)
            elif kind == 1:
                log.plant_state(*args)
            elif kind == 2:
                log.signals(*args)
            else:
                event_log.event(*args)
        log.close(summary)
    return sides


def _collect(path: PathLike, shift: int, events: list[tuple[int, int, int, tuple[Any, ...]]]
             ) -> int:
    """Append the log's frames, states and signals to ``events`` as (t, kind, seq, args)."""
    seq = len(events)
    frames = 0
    for frame, tx, rx, sender in read_frames(path):
        seq += 1
        frames += 1
        events.append((rx + shift, 0, seq, (frame, tx + shift, rx + shift, sender)))
    kinds = {topic: info.kind for topic, info in channels(path).items()}
    wanted = [t for t, kind in kinds.items() if kind in ("plant_state", "signals")
              or t == TOPIC_EVENTS]
    for topic, t, msg in read_topics(path, wanted) if wanted else ():
        seq += 1
        if topic == TOPIC_STATE:
            state = tuple(float(msg[k]) for k in STATE_FIELDS)
            events.append((t + shift, 1, seq, (t + shift, state, float(msg["force_n"]),
                                               bool(msg["at_limit"]))))
        elif topic == TOPIC_EVENTS:  # its /log line is written again with it
            fields = {k: v for k, v in msg.items() if k not in ("t_ns", "source", "kind")}
            events.append((t + shift, 3, seq, (t + shift, msg["source"], msg["kind"], fields)))
        else:  # signals: the frames topic is not among the wanted ones
            events.append((t + shift, 2, seq, (topic, t + shift, msg)))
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
        if "plant_start" in s.metadata:  # plant t = 0 on the merged clock
            origin = int(s.metadata["plant_start"]["origin_ns"]) + s.shift_ns
            records["plant_start"] = {"origin_ns": str(origin)}
        for name, record in s.metadata.items():
            records[f"{s.side}.{name}"] = record
    return records
