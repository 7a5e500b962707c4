"""Put a log's frames back onto a python-can bus with their original timing.

Frames go out in log order, each when its recorded rx time comes round again: frame i of
repetition k is due at ``(rx_i - start + k * period) / rate`` after the replay began, where
``start`` is the window's start (the first frame's rx time plus ``start_s``) and ``period`` is
the window's length. ``rate`` 0 sends as fast as the bus takes them.

Two clocks. :class:`WallClock` sleeps, then spins the last ``spin_s`` (Linux's ``sleep``
overshoots by 50-100 us, spinning is exact to the clock's resolution), and the report says how
late each frame was handed to the bus (p50/p99/max). :class:`VirtualClock` never waits: it
jumps to each due time, so the send-time error is 0 by construction and each message's
timestamp is its due time on the log's own clock (the original rx time at rate 1): a receiver
on a bus that keeps timestamps (python-can's virtual bus with ``preserve_timestamps``) can
check ordering and timing exactly.

Call sequence: ``ReplayOptions(...)`` -> ``replay(path, bus, options)`` -> read the report.
"""

from __future__ import annotations

import itertools
import os
import statistics
import time
from array import array
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol

from rig.bus.frame_io import SocketcanIO, frame_io
from rig.bus.frames import Frame, TimedFrame
from rig.errors import BusError, ConfigError
from rig.logs.loop_delay import LatencyStats
from rig.logs.reader import read_frames
from rig.rig_config import seconds_to_ns

if TYPE_CHECKING:
    import can

PathLike = str | os.PathLike[str]
_SFF_MAX, _EFF_MAX = 0x7FF, 0x1FFF_FFFF
# Frames read and decoded before the clock starts (about 80 s of the rig's traffic, some
# 30 MB), so that reading the log (30-100 us a frame) stays out of the timed loop; a longer
# log's rest is read as it goes.
READ_AHEAD = 100_000


class Clock(Protocol):
    """Where the replay's time comes from; integer ns from an arbitrary origin."""

    def now_ns(self) -> int: ...

    def sleep_until(self, t_ns: int) -> None:
        """Return at ``t_ns`` or (when already past it) at once."""


class WallClock:
    """``time.perf_counter_ns``: sleeps until ``spin_s`` before the due time, then spins."""

    def __init__(self, spin_s: float = 0.0002) -> None:
        self._spin_ns = seconds_to_ns(spin_s, "spin time")

    def now_ns(self) -> int:
        return time.perf_counter_ns()

    def sleep_until(self, t_ns: int) -> None:
        left = t_ns - time.perf_counter_ns() - self._spin_ns
        if left > 0:
            time.sleep(left * 1e-9)
        while time.perf_counter_ns() < t_ns:
            pass


class VirtualClock:
    """Time that only moves when the replay says so."""

    def __init__(self) -> None:
        self._now = 0

    def now_ns(self) -> int:
        return self._now

    def sleep_until(self, t_ns: int) -> None:
        self._now = max(self._now, t_ns)


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how fast. Offsets in seconds from the log's first frame (``end_s``
    None: to the last frame); ``ids`` keeps only those CAN IDs (as logged); ``remap`` maps a
    logged ID to the ID sent; ``loop`` repeats the window that many times."""

    rate: float = 1.0
    start_s: float = 0.0
    end_s: float | None = None
    loop: int = 1
    ids: frozenset[int] | None = None
    remap: Mapping[int, int] = field(default_factory=dict)
    send_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.rate >= 0 or self.rate == float("inf"):
            raise ConfigError(f"rate must be a finite number >= 0, got {self.rate!r}")
        seconds_to_ns(self.start_s, "start offset")
        if self.end_s is not None and not self.end_s > self.start_s:
            raise ConfigError(f"the end offset ({self.end_s} s) must lie after the start "
                              f"({self.start_s} s)")
        if not isinstance(self.loop, int) or self.loop < 1:
            raise ConfigError(f"loop must be a whole number >= 1, got {self.loop!r}")
        for old, new in self.remap.items():
            if not (0 <= old <= _EFF_MAX and 0 <= new <= _EFF_MAX):
                raise ConfigError(f"remap 0x{old:X}:0x{new:X}: IDs must fit 29 bits")


@dataclass(frozen=True)
class ReplayReport:
    """What went out. ``error`` is the send-time error (actual - due, late > 0) over every
    frame, None at rate 0 (nothing was due); ``duration_s`` is on the replay's clock."""

    frames: int
    loops: int
    duration_s: float
    clock: Literal["wall", "virtual"]
    rate: float
    error: LatencyStats | None
    skipped: int  # frames of the window left out by the ID filter (once, not per loop)

    def describe(self) -> str:
        head = (f"replayed {self.frames} frames ({self.loops} x the window, {self.skipped} "
                f"filtered out) in {self.duration_s:.3f} s on the {self.clock} clock")
        e = self.error
        if self.frames == 0:
            return "nothing replayed: no frame of the log lies in the window and filter"
        if e is None:
            return f"{head}, as fast as possible"
        return (f"{head} at rate {self.rate:g}; send-time error p50 {e.median_s * 1e6:.1f} us, "
                f"p99 {e.p99_s * 1e6:.1f} us, max {e.max_s * 1e6:.1f} us")


def _window(frames: Iterable[TimedFrame], opts: ReplayOptions) -> Iterator[TimedFrame]:
    """The frames whose rx time lies in [first + start_s, first + end_s)."""
    start = end = -1
    for tf in frames:
        if start < 0:
            first = tf.rx_ns
            start = first + seconds_to_ns(opts.start_s, "start offset")
            end = -1 if opts.end_s is None else first + seconds_to_ns(opts.end_s, "end offset")
        if tf.rx_ns < start:
            continue
        if end >= 0 and tf.rx_ns >= end:
            return
        yield tf


def _outgoing(frame: Frame, remap: Mapping[int, int]) -> Frame:
    new = remap.get(frame.can_id)
    if new is None:
        return frame
    if not frame.is_extended and new > _SFF_MAX:
        raise ConfigError(f"remap 0x{frame.can_id:X}:0x{new:X}: a standard (11-bit) frame "
                          "cannot take a 29-bit ID")
    return frame._replace(can_id=new)


def replay(path: PathLike, bus: can.BusABC, options: ReplayOptions | None = None, *,
           clock: Clock | None = None) -> ReplayReport:
    """Send the frames of the log at ``path`` onto ``bus`` (opened and closed by the caller).

    ``clock`` defaults to a :class:`WallClock`. A send the bus refuses raises
    :class:`BusError` naming the frame.
    """
    import can

    opts = options or ReplayOptions()
    clock = clock or WallClock()
    window = _window(read_frames(path), opts)
    ahead = list(itertools.islice(window, READ_AHEAD))  # before the clock starts
    if not ahead:
        return ReplayReport(0, opts.loop, 0.0, _clock_name(clock), opts.rate, None, 0)
    first = ahead[0]
    frames: Iterable[TimedFrame] = itertools.chain(ahead, window)
    period = 0
    if opts.loop > 1:  # each repetition goes over the window again
        frames = list(frames)
        period = _period(frames, opts)
    errors = array("q")
    sent = skipped = 0
    # onto SocketCAN, the bus's own socket: one system call a frame where python-can's send
    # makes three (select, send, a clock read; 273 us against 100 us in User-Mode Linux)
    io = frame_io(bus)
    socketcan = io if isinstance(io, SocketcanIO) else None
    log_start = first.rx_ns
    t0 = clock.now_ns()
    for k in range(opts.loop):
        for tf in frames:
            if opts.ids is not None and tf.frame.can_id not in opts.ids:
                skipped += k == 0
                continue
            offset = tf.rx_ns - log_start + k * period  # ns on the log's clock
            scaled = round(offset / opts.rate) if opts.rate else 0
            clock.sleep_until(t0 + scaled)
            actual = clock.now_ns()
            # The message carries its due time on the log's clock (what a virtual bus keeps).
            stamp = log_start + (scaled if opts.rate else offset)
            frame = _outgoing(tf.frame, opts.remap)
            try:
                if socketcan is not None:  # (the kernel stamps what it receives)
                    socketcan.send_within(frame, opts.send_timeout_s)
                else:
                    bus.send(frame.to_message(stamp / 1e9), timeout=opts.send_timeout_s)
            except (can.CanError, BusError) as exc:
                raise BusError(f"the bus refused frame {sent} (0x{frame.can_id:X}, due "
                               f"{offset / 1e9:.6f} s into the replay): {exc}") from exc
            errors.append(actual - t0 - scaled)
            sent += 1
    return ReplayReport(
        frames=sent, loops=opts.loop, duration_s=(clock.now_ns() - t0) / 1e9,
        clock=_clock_name(clock), rate=opts.rate,
        error=LatencyStats.of(list(errors)) if opts.rate else None, skipped=skipped)


def _clock_name(clock: Clock) -> Literal["wall", "virtual"]:
    return "virtual" if isinstance(clock, VirtualClock) else "wall"


def _period(frames: list[TimedFrame], opts: ReplayOptions) -> int:
    """The window's length, ns: to ``end_s`` when given, else to the last frame plus the
    median gap between frames, so that the seam between repetitions looks like the rest."""
    if opts.end_s is not None:
        return seconds_to_ns(opts.end_s - opts.start_s, "window")
    rx = [tf.rx_ns for tf in frames]
    gaps = [b - a for a, b in itertools.pairwise(rx)]
    return rx[-1] - rx[0] + (round(statistics.median(gaps)) if gaps else 1)
