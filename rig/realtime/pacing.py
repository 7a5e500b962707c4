"""What real-time pacing achieved, measured while it runs: jitter, lateness, overruns, load.

For the control period (the timer that paces the loop: the controller's ``"sync"``, the drive's
supervision ``"watchdog"``, named in the summary as ``timer``):

- *lateness*: when the timer fired, less when it was due (ns; >= 0);
- *period jitter*: ``|interval - period|`` between consecutive firings, the control-period
  jitter a receiver of the SYNCs sees;
- *overruns*: firings a whole period or more late, counted by cause (the runner's: its wait
  returned late, or it was busy). A timer that keeps its grid fires once per missed period
  after a stall (the drive's supervision); the controller's SYNC skips the missed cycles
  (one late firing, the cycles in its ``syncs_skipped``).

For every frame: *rx handling*, from the bus's receive timestamp (the kernel's, on socketcan)
to the handler that took it, i.e. the receive path's own latency. And *load*: the share of wall
time spent outside the bus wait, in handlers, logging and bookkeeping.
"""

from __future__ import annotations

from array import array
from itertools import pairwise

from rig.logs.loop_delay import LatencyStats


class Pacing:
    """Collects the samples; :meth:`summary` reduces them (all times in ns, reported in s)."""

    def __init__(self, period_tag: str | None = None, period_ns: int = 0) -> None:
        self.period_tag = period_tag
        self.period_ns = period_ns
        self._late = array("q")
        self._fired = array("q")
        self._rx = array("q")
        self._causes: dict[str, int] = {}

    def fired(self, tag: str, due_ns: int, at_ns: int) -> bool:
        """Record a timer firing at ``at_ns`` that was due at ``due_ns``; whether it was an
        overrun of the control period (a whole period or more late)."""
        if tag != self.period_tag:
            return False
        late = at_ns - due_ns
        self._late.append(late)
        self._fired.append(at_ns)
        return late >= self.period_ns

    def overrun(self, cause: str) -> None:
        """Count an overrun (``fired`` said so) by its cause (the runner's)."""
        self._causes[cause] = self._causes.get(cause, 0) + 1

    def handled(self, latency_ns: int) -> None:
        self._rx.append(latency_ns)

    def summary(self, wall_ns: int, busy_ns: int) -> dict[str, object]:
        out: dict[str, object] = {
            "rx_handling": LatencyStats.of(list(self._rx)).as_dict(),
            "load": busy_ns / wall_ns if wall_ns > 0 else 0.0,
        }
        if self.period_tag is not None:
            fired, period = self._fired, self.period_ns
            jitter = [abs(b - a - period) for a, b in pairwise(fired)]
            out.update({
                "timer": self.period_tag,
                "control_period_s": period * 1e-9,
                "cycles": len(fired),
                "period_jitter": LatencyStats.of(jitter).as_dict(),
                "lateness": LatencyStats.of(list(self._late)).as_dict(),
                "overruns": sum(1 for late in self._late if late >= period),  # as fired()
                "overrun_causes": dict(self._causes),
            })
        return out
