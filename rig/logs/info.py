"""What a run log holds, at a glance: duration, channels and counts, nodes seen, the run's
configuration, the delays it really had and its bus load (``dip-rig log info``)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from rig.bus.frames import TimedFrame
from rig.bus.wire_timing import frame_bits
from rig.errors import LogFormatError
from rig.logs.loop_delay import LoopDelays, measure_loop_delays
from rig.logs.reader import ChannelInfo, channels, read_frames, read_metadata, topics

PathLike = str | os.PathLike[str]
DEFAULT_BITRATE = 500_000


@dataclass(frozen=True)
class LogInfo:
    """Times in ns of the run's clock; ``bus_load`` is the fraction of ``duration_ns`` the
    frames occupy at ``bitrate`` with worst-case bit stuffing: an upper bound, close to what
    the virtual bus counts (it uses the same frame lengths)."""

    path: str
    size_bytes: int
    finished: bool  # a summary record: the writer closed the file (else: killed, recover it)
    first_ns: int
    last_ns: int
    channels: dict[str, ChannelInfo]
    counts: dict[str, int]
    senders: dict[str, int]
    frames_by_id: dict[int, int]
    metadata: dict[str, dict[str, str]]
    delays: LoopDelays
    bitrate: int
    bitrate_from_log: bool
    bus_bits: int

    @property
    def recovered(self) -> bool:
        """Written by ``dip-rig log recover`` (a ``recovery`` record)."""
        return "recovery" in self.metadata

    @property
    def exit(self) -> str:
        """How the run ended, by its summary: "ok", "error: ..." or "" (no summary)."""
        return self.metadata.get("summary", {}).get("log.exit", "")

    @property
    def failed(self) -> bool:
        """The run raised or was refused after its log was opened (``log.exit`` not ok)."""
        return self.exit not in ("", "ok")

    @property
    def state(self) -> str:
        """One line: finished, failed, recovered (and what was lost), or not finished."""
        if self.failed:
            state = f"run failed ({self.exit})"
        elif self.finished:
            state = "finished"
        elif self.recovered:
            state = "recovered: the run's writer did not finish it"
        else:
            return "not finished (no summary: run dip-rig log recover)"
        if self.recovered:
            rec = self.metadata["recovery"]
            lost = [f"{rec.get('chunks_lost', '0')} damaged chunks",
                    f"{rec.get('bytes_lost', '?')} bytes"]
            state += ("; " if self.finished or self.failed else ", ") + (
                f"recovered from {rec.get('source', '?')}, lost " + ", ".join(lost))
        return state

    @property
    def duration_ns(self) -> int:
        return self.last_ns - self.first_ns

    @property
    def bus_load(self) -> float:
        d = self.duration_ns
        return self.bus_bits / self.bitrate / (d * 1e-9) if d > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": self.path, "size_bytes": self.size_bytes, "finished": self.finished,
            "recovered": self.recovered, "failed": self.failed, "exit": self.exit,
            "state": self.state,
            "first_ns": self.first_ns, "last_ns": self.last_ns,
            "duration_s": self.duration_ns * 1e-9,
            "channels": {t: {"messages": self.counts.get(t, 0), "encoding": c.message_encoding,
                             "schema": c.schema_name, "kind": c.kind}
                         for t, c in self.channels.items()},
            "senders": self.senders,
            "frames_by_id": {f"0x{k:03X}": v for k, v in sorted(self.frames_by_id.items())},
            "metadata": self.metadata, "delays": self.delays.as_dict(),
            "bitrate": self.bitrate, "bitrate_from_log": self.bitrate_from_log,
            "bus_load": self.bus_load,
        }


def _bitrate(meta: dict[str, dict[str, str]], default: int) -> tuple[int, bool]:
    rig = meta.get("config", {}).get("rig")
    if rig is None:
        return default, False
    try:
        return int(json.loads(rig)["bitrate"]), True
    except (ValueError, KeyError, TypeError) as exc:
        raise LogFormatError(f"the log's rig configuration has no usable bitrate: {exc}") \
            from exc


class _Tally:
    """Counts frames as they stream past to measure_loop_delays (one pass, nothing kept)."""

    def __init__(self) -> None:
        self.senders: dict[str, int] = {}
        self.by_id: dict[int, int] = {}
        self.bits = 0
        self.first_tx = self.last_rx = -1

    def __call__(self, frames: Iterable[TimedFrame]) -> Iterator[TimedFrame]:
        for tf in frames:
            f = tf.frame
            self.senders[tf.sender] = self.senders.get(tf.sender, 0) + 1
            self.by_id[f.can_id] = self.by_id.get(f.can_id, 0) + 1
            self.bits += frame_bits(len(f.data), f.is_extended)
            self.first_tx = tf.tx_ns if self.first_tx < 0 else min(self.first_tx, tf.tx_ns)
            self.last_rx = max(self.last_rx, tf.rx_ns)
            yield tf


def log_info(path: PathLike, *, bitrate: int = DEFAULT_BITRATE) -> LogInfo:
    """Read ``path`` (three passes: metadata, counts, frames); ``bitrate`` (bit/s) is for a
    log whose configuration does not name one (a python-can log)."""
    meta = read_metadata(path)
    infos = channels(path)
    counts = topics(path)
    tally = _Tally()
    delays = measure_loop_delays(tally(read_frames(path)))
    summary = meta.get("summary", {})
    first, last = tally.first_tx, tally.last_rx
    try:
        if summary:
            first = min(first, int(summary["log.first_ns"])) if first >= 0 else int(
                summary["log.first_ns"])
            last = max(last, int(summary["log.last_ns"]))
    except (KeyError, ValueError) as exc:
        raise LogFormatError(f"{os.fspath(path)}: the summary lacks its log times: {exc}") \
            from exc
    rate, from_log = _bitrate(meta, bitrate)
    return LogInfo(
        path=os.fspath(path), size_bytes=os.path.getsize(path), finished="summary" in meta,
        first_ns=max(first, 0), last_ns=max(last, 0), channels=infos, counts=counts,
        senders=tally.senders, frames_by_id=tally.by_id, metadata=meta, delays=delays,
        bitrate=rate, bitrate_from_log=from_log, bus_bits=tally.bits)
