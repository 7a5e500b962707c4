"""Export a run log to the formats other CAN and analysis tools read: frames to candump log,
ASC or BLF through python-can's own writers, decoded signals to CSV.
"""

from __future__ import annotations

import csv
import os
from datetime import datetime
from pathlib import Path
from typing import Any

from rig.errors import ConfigError, LogFormatError
from rig.logs.output_file import whole_or_absent
from rig.logs.reader import channels, read_topics, signal_keys

PathLike = str | os.PathLike[str]

#: Suffix → what python-can writes for it.
FRAME_FORMATS = {".log": "candump log", ".asc": "Vector ASC", ".blf": "Vector BLF"}

# python-can writes no BLF date for times before 1990 (a run's clock starts at 0), but still
# measures offsets from the first frame's millisecond.
_BLF_EPOCH_MIN_S = 631152000.0


def _run_start(log: PathLike) -> int | None:
    from rig.logs.reader import read_metadata
    from rig.logs.run_meta import start_epoch_ns

    return start_epoch_ns(read_metadata(log))


def _asc_writer(out: PathLike, start_s: float) -> Any:
    """python-can's ASC writer, its ``date`` and ``Begin Triggerblock`` lines dated
    ``start_s`` (Unix s, to the ms) instead of the time of the export."""
    import can

    class RunAscWriter(can.ASCWriter):
        def _format_header_datetime(self, dt: datetime) -> str:
            # ASC dates carry three millisecond digits; python-can 4.x writes 38 ms as ".38"
            # (unpadded), which readers take as 380 ms
            start = datetime.fromtimestamp(start_s)
            return start.strftime(self.FORMAT_DATE.format(f"{start.microsecond // 1000:03d}"))

    return RunAscWriter(out)


def export_frames(log: PathLike, out: PathLike) -> int:
    """Write the frames of ``log`` to ``out`` in the format its suffix names (.log, .asc, .blf);
    returns the number of frames written.

    Dates: a log that says when its run clock read 0 (``rig.logs.run_meta.start_epoch_ns``:
    a virtual-time run's recorded start, a real-time run's clock) is exported at that date,
    so can-utils, CANalyzer and Foxglove see a real date: candump lines carry Unix times;
    ASC's header date is the run's start and its times count from there (not from the first
    frame: the first second keeps its timing); BLF's header holds the start (to the ms, as
    BLF does) and each frame its ns offset from it. A log without a start (python-can's own)
    is exported with its times as they are. The channel is the frame's ``header.frame_id``.
    BLF keeps times to the ns (python-can truncates seconds * 1e9, so each time is nudged
    half a ns up first), ASC and candump to 1 us.
    """
    import can

    from rig.logs.can_plugin import McapReader, s_to_ns

    suffix = Path(out).suffix.lower()
    if suffix not in FRAME_FORMATS:
        raise ConfigError(
            f"cannot export frames to {os.fspath(out)!r}: the suffix must be one of "
            f"{', '.join(f'{k} ({v})' for k, v in FRAME_FORMATS.items())}")
    start_ns = _run_start(log)
    reader = McapReader(log)
    count = 0
    start_ms_ns = 0 if start_ns is None else start_ns - start_ns % 1_000_000
    with whole_or_absent(out) as partial:
        if suffix == ".asc" and start_ns is not None:
            writer = _asc_writer(partial, start_ns * 1e-9)
        else:
            writer = can.Logger(partial)
        blf = writer if isinstance(writer, can.BLFWriter) else None
        try:
            if suffix == ".asc" and start_ns is not None:
                writer.log_event("Start of measurement", 0.0)  # times count from the start
            for msg in reader:
                if blf is not None:
                    if count == 0 and (start_ns is not None
                                       or msg.timestamp < _BLF_EPOCH_MIN_S):
                        blf.start_timestamp = 0.0  # offsets from the run clock's 0, exact
                    if start_ns is not None:  # the offset from the ms the header will hold
                        msg.timestamp = (s_to_ns(msg.timestamp) + start_ns - start_ms_ns) * 1e-9
                    msg.timestamp += 0.5e-9  # truncation then lands on the logged ns
                elif suffix == ".log" and start_ns is not None:
                    msg.timestamp = (s_to_ns(msg.timestamp) + start_ns) / 1e9
                writer.on_message_received(msg)
                count += 1
            if blf is not None and start_ns is not None:
                blf.start_timestamp = start_ms_ns / 1e9  # the header's dates, written by stop()
                blf.stop_timestamp = blf.start_timestamp + (blf.stop_timestamp or 0.0)
        finally:
            writer.stop()
    return count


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
        for key in signal_keys(info):
            if key not in columns:
                columns.append(key)
    rows = 0
    with (whole_or_absent(csv_path) as partial,
          open(partial, "w", newline="", encoding="utf-8") as f):
        out = csv.writer(f)
        out.writerow(["topic", "t_ns", *columns])
        if topics:
            for topic, t_ns, msg in read_topics(log, topics):
                out.writerow([topic, t_ns, *(msg.get(key, "") for key in columns)])
                rows += 1
    return rows

