"""The real-time run clock, and the bridge from python-can's timestamps onto it.

A run clock reads CLOCK_MONOTONIC in integer ns, less an epoch (a CLOCK_MONOTONIC value in ns).
Why CLOCK_MONOTONIC: every process on one machine reads the same one and it never steps, so a
tx time taken in one process and an rx time taken in another subtract to a true latency, and
two processes given the same epoch share one run clock.

python-can's timestamps are CLOCK_REALTIME seconds (a float): socketcan reports the kernel's
receive time of each frame (SO_TIMESTAMPNS), the virtual interface stamps ``time.time()`` at
send. :meth:`RunClock.from_timestamp` converts them with the offset CLOCK_REALTIME -
CLOCK_MONOTONIC, measured at start (the tightest of a few bracketing reads) and again by
:meth:`RunClock.refresh`, which the runner calls about once a second: NTP may slew
CLOCK_REALTIME, and a step of it between two refreshes shows as wrong rx times until the next
one. ``offset_drift_ns`` keeps the largest change seen. Processes that must convert one kernel
timestamp to the same run time (the two sides of a run: each handles a frame as of its rx
time, and the log must re-simulate) share one measured offset instead: given one, a clock
keeps it, and ``refresh`` only measures how far the true offset has drifted from it. A float
timestamp near 1.7e9 s resolves about 0.24 us, well below the delays measured here.
"""

from __future__ import annotations

import time

_BRACKETS = 5


def realtime_offset_ns() -> int:
    """CLOCK_REALTIME - CLOCK_MONOTONIC now, ns: the tightest of a few bracketing reads."""
    best_width, best = None, 0
    for _ in range(_BRACKETS):
        before = time.monotonic_ns()
        real = time.time_ns()
        after = time.monotonic_ns()
        if best_width is None or after - before < best_width:
            best_width, best = after - before, real - (before + after) // 2
    return best


class RunClock:
    """Integer ns of CLOCK_MONOTONIC since ``epoch_ns`` (default: now)."""

    def __init__(self, epoch_ns: int | None = None, offset_ns: int | None = None) -> None:
        self.epoch_ns = time.monotonic_ns() if epoch_ns is None else epoch_ns
        self.fixed_offset = offset_ns is not None
        self.offset_ns = realtime_offset_ns() if offset_ns is None else offset_ns
        self.start_offset_ns = self.offset_ns
        self.offset_drift_ns = 0

    def now_ns(self) -> int:
        """Run-clock time now, ns."""
        return time.monotonic_ns() - self.epoch_ns

    def from_timestamp(self, timestamp_s: float) -> int:
        """A python-can timestamp (CLOCK_REALTIME, s) on the run clock, ns."""
        whole = int(timestamp_s)
        ns = whole * 1_000_000_000 + round((timestamp_s - whole) * 1e9)
        return ns - self.offset_ns - self.epoch_ns

    def refresh(self) -> None:
        """Measure the realtime-monotonic offset again (NTP may have slewed CLOCK_REALTIME);
        a shared (given) offset is kept, its drift only measured."""
        measured = realtime_offset_ns()
        if not self.fixed_offset:
            self.offset_ns = measured
        drift = abs(measured - self.start_offset_ns)
        if drift > self.offset_drift_ns:
            self.offset_drift_ns = drift
