"""Stepping the plant FMU to an exact instant: the one rule that both clocks share.

The FMU steps on its communication grid (whole steps from its start). When a node acts between
grid points (a SYNC samples the sensors, a command changes the force), the plant is first
stepped to exactly that instant by a part step, then goes on to the next grid point. States are
logged, and the observer called, on the grid only, so virtual and real time give the same
``/plant/state`` grid and can be compared point by point. With a log, the Foxglove view of the
pendulum (rig.logs.foxglove: ``/plant/tf``, ``/plant/angles``) follows the same grid at 100 Hz.

The virtual-time master (cosim.virtual.master)
calls :meth:`PlantStepper.advance` with virtual time; the
real-time plant side (cosim.realtime.plant_side) with the wall-clock time since the plant started.

Call sequence: ``plant.start(...)`` -> ``PlantStepper(plant, ...)`` -> ``advance(t)`` with
non-decreasing ``t`` (an earlier ``t`` is a no-op), ``force`` set between calls -> read
``plant_ns``, ``steps``, ``stop_reason`` and ``stop_ns``. Times are on the caller's clock,
whose ``start_ns`` is the plant's t = 0 (the virtual master's clock, where a bring-up may
come first; the real-time plant side passes plant time); the observer gets plant time.
"""

from __future__ import annotations

from collections.abc import Callable

from cosim.plant.fmu_plant import Plant
from rig.logs.foxglove import PlantView
from rig.logs.writer import RunLogWriter

# Called at every plant grid step with (plant time ns, state); a returned string stops the run.
StepObserver = Callable[[int, tuple[float, ...]], str | None]


class PlantStepper:
    """Steps ``plant`` to given times of the caller's clock (ns; the plant's t = 0 at
    ``start_ns``) holding ``force`` (N).

    ``log_offset_ns`` is added to the caller's time of each logged state: the run clock's
    time of the caller's 0 (0 in virtual time). The observer's first non-None answer is kept
    in ``stop_reason``; stepping goes on regardless (the caller decides when to stop).
    """

    # No __slots__: CPython 3.11's inline instance values read faster here (measured).

    def __init__(self, plant: Plant, step_ns: int, *, log: RunLogWriter | None = None,
                 observer: StepObserver | None = None, log_offset_ns: int = 0,
                 start_ns: int = 0) -> None:
        self.plant = plant
        self.step_ns = step_ns
        self.force = 0.0
        self.start_ns = start_ns
        self.plant_ns = start_ns + plant.time_ns  # caller's clock, as every time here
        self.next_grid = self.plant_ns + step_ns
        self.steps = 0
        self.stop_reason: str | None = None
        self.stop_ns: int | None = None  # the grid step that gave stop_reason
        self._log = log
        self._observer = observer
        self._offset = log_offset_ns
        self._view: PlantView | None = None
        self._show_at = 0  # log time of the next state the view shows
        if log is not None:
            t0 = self.plant_ns + log_offset_ns
            self._view = PlantView(log, plant.params, origin_ns=t0)
            self._show_at = self._view.show(t0, plant.state())

    def advance_to_grid(self, t_ns: int) -> None:
        """Step the FMU by whole grid steps up to ``t_ns`` (not beyond)."""
        self.advance(t_ns - t_ns % self.step_ns)

    def advance(self, t_ns: int) -> None:
        """Step the FMU to exactly ``t_ns``: whole grid steps, then the part step to t_ns."""
        plant_ns = self.plant_ns
        if plant_ns >= t_ns:
            return
        plant, log, observer, force = self.plant, self._log, self._observer, self.force
        next_grid, start = self.next_grid, self.start_ns
        watched = log is not None or observer is not None
        while next_grid <= t_ns:  # whole grid steps (from a part step's end to the grid)
            if watched:
                s = plant.step_state(force, next_grid - plant_ns)
                if log is not None:
                    t_log = next_grid + self._offset
                    log.plant_state(t_log, s, force, plant.at_limit())
                    if t_log >= self._show_at:
                        self._show_at = self._view.show(t_log, s)  # type: ignore[union-attr]
                if observer is not None and self.stop_reason is None:
                    self.stop_reason = observer(next_grid - start, s)
                    if self.stop_reason is not None:
                        self.stop_ns = next_grid
            else:
                plant.step_held(force, next_grid - plant_ns)
            plant_ns = next_grid
            next_grid += self.step_ns
            self.steps += 1
            # keep the attributes current: a failing step above leaves them right
            self.plant_ns, self.next_grid = plant_ns, next_grid
        if plant_ns < t_ns:  # the part step to an instant between grid points
            plant.step_held(force, t_ns - plant_ns)
            self.plant_ns = t_ns
