"""Export a run log to the formats other CAN and analysis tools read: frames to candump log,
ASC or BLF through python-can's own writers, decoded signals to CSV.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from rig.errors import ConfigError, LogFormatError
from rig.logs.reader import channels, read_topics

PathLike = str | os.PathLike[str]

#: Suffix → what python-can writes for it.
FRAME_FORMATS = {".log": "candump log", ".asc": "Vector ASC", ".blf": "Vector BLF"}

# BLF stores its start time as a calendar date; python-can writes none for times before 1990
# (a run's clock starts at 0), but still measures offsets from the first frame's millisecond.
_BLF_EPOCH_MIN_S = 631152000.0


def export_frames(log: PathLike, out: PathLike) -> int:
    """Write the frames of ``log`` to ``out`` in the format its suffix names (.log, .asc, .blf);
    returns the number of frames written.

    Timestamps are rx times in seconds (run-clock seconds for a virtual-time run); the channel
    is the frame's ``header.frame_id``. BLF keeps them to the ns (python-can truncates
    seconds * 1e9, so each time is nudged half a ns up first), ASC and candump to 1 us.
    """
    import can

    from rig.logs.can_plugin import McapReader

    suffix = Path(out).suffix.lower()
    if suffix not in FRAME_FORMATS:
        raise ConfigError(
            f"cannot export frames to {os.fspath(out)!r}: the suffix must be one of "
            f"{', '.join(f'{k} ({v})' for k, v in FRAME_FORMATS.items())}")
    reader = McapReader(log)
    count = 0
    writer = can.Logger(out)
    blf = writer if isinstance(writer, can.BLFWriter) else None
    try:
        for msg in reader:
            if blf is not None:
                if count == 0 and msg.timestamp < _BLF_EPOCH_MIN_S:
                    blf.start_timestamp = 0.0  # offsets from 0, as the reader will assume
                msg.timestamp += 0.5e-9  # truncation then lands on the logged ns
            writer.on_message_received(msg)
            count += 1
    except BaseException:
        writer.stop()
        Path(out).unlink(missing_ok=True)  # no half export that looks whole
        raise
    writer.stop()
    return count


def _signal_keys(schema: bytes, topic: str) -> list[str]:
    try:
        keys = json.loads(schema)["properties"]
    except (ValueError, KeyError, TypeError) as exc:
        raise LogFormatError(f"signal topic {topic!r} has no usable JSON schema") from exc
    return [str(k) for k in keys]


def export_signals_csv(
    log: PathLike, csv_path: PathLike, topics: list[str] | None = None
) -> int:
    """Write the decoded-signal topics of ``log`` (or the given ``topics``) to CSV; returns
    the number of rows.

    One row per message: ``topic``, ``t_ns`` (log time, ns), then one column per signal name
    across all exported topics, empty where a topic has no such signal and ``nan`` where the
    logged value was non-finite.
    """
    infos = channels(log)
    if topics is None:
        topics = [t for t, info in infos.items() if info.kind == "signals"]
    columns: list[str] = []
    for topic in topics:
        info = infos.get(topic)
        if info is None:
            raise LogFormatError(f"{os.fspath(log)} has no topic {topic!r}")
        for key in _signal_keys(info.schema, topic):
            if key not in columns:
                columns.append(key)
    rows = 0
    try:
        with open(csv_path, "w", newline="", encoding="utf-8") as f:
            out = csv.writer(f)
            out.writerow(["topic", "t_ns", *columns])
            if topics:
                for topic, t_ns, msg in read_topics(log, topics):
                    out.writerow([topic, t_ns, *(msg.get(key, "") for key in columns)])
                    rows += 1
    except BaseException:
        Path(csv_path).unlink(missing_ok=True)  # no half export that looks whole
        raise
    return rows

