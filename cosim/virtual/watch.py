"""The judge of a run, step by step on the plant grid: ISE, extremes, fall, pruning.

Its own module so that it can be one of the compiled hot modules (rig.compiled): the virtual
master and the real-time plant side call it at every plant grid step. Built from a run's
configuration by ``cosim.virtual.episode.episode_watch``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final

from rig.rig_config import NS, seconds_to_ns

DEG: Final = math.pi / 180
PRUNED: Final = "pruned: the ISE passed its bound"


class EpisodeWatch:
    """Per plant step: ISE, extremes, the last second's extremes, fall detection, progress.

    A :data:`cosim.plant.stepper.StepObserver`; the virtual master and the real-time plant side
    both call it on the plant grid with plant time (ns since the plant started).
    """

    def __init__(self, *, fall_angle_deg: float, duration_s: float, track_end_m: float,
                 step_ns: int, on_progress: Callable[[float], None] | None = None,
                 ise_bound: float | None = None) -> None:
        self.fall = fall_angle_deg * DEG  # either link beyond it (rad): fallen
        self.tail_from = seconds_to_ns(max(duration_s - 1.0, 0.0), "tail")
        self.peak = [0.0, 0.0, 0.0]  # max |x|, |theta1|, |theta2| over the run
        self.tail = [0.0, 0.0, 0.0]  # the same over the last second
        self.tail_steps = 0  # plant steps seen in the last second: none, nothing is judged
        self.limit = track_end_m  # |x| (m) at which the cart is at its end stop
        self.ise = 0.0  # sum over states of the integral of x_i^2 (SI units, s)
        # the running ISE never decreases: past the bound, the run can only end above it
        self.ise_bound = math.inf if ise_bound is None else ise_bound
        self.dt = step_ns * 1e-9
        self.on_progress = on_progress
        self.next_progress = NS // 10

    def __call__(self, t_ns: int, s: tuple[float, ...]) -> str | None:
        x, th1, th2, dx, w1, w2 = s
        # right-endpoint rule on the plant grid
        self.ise += (x * x + th1 * th1 + th2 * th2 + dx * dx + w1 * w1 + w2 * w2) * self.dt
        ax, a1, a2 = abs(x), abs(th1), abs(th2)
        peak = self.peak
        if ax > peak[0]:
            peak[0] = ax
        if a1 > peak[1]:
            peak[1] = a1
        if a2 > peak[2]:
            peak[2] = a2
        if t_ns >= self.tail_from:
            self.tail_steps += 1
            tail = self.tail
            tail[0], tail[1], tail[2] = max(tail[0], ax), max(tail[1], a1), max(tail[2], a2)
        if self.on_progress is not None and t_ns >= self.next_progress:
            self.next_progress += NS // 10
            self.on_progress(t_ns * 1e-9)
        if a1 > self.fall or a2 > self.fall:
            return "fell: a link passed the fall angle"
        if ax >= self.limit:
            return "fell: the cart hit the end of the track"
        if self.ise > self.ise_bound:
            return PRUNED
        return None
