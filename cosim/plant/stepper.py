"""Stepping the plant FMU to an exact instant: the one rule that both clocks share.

The FMU steps on its communication grid (whole steps from its start). When a node acts between
grid points (a SYNC samples the sensors, a command changes the force), the plant is first
stepped to exactly that instant by a part step, then goes on to the next grid point. States are
logged, and the observer called, on the grid only, so virtual and real time give the same
``/plant/state`` grid and can be compared point by point. With a log, the Foxglove view of the
pendulum (rig.logs.foxglove: ``/plant/tf``, ``/plant/angles``) follows the same grid at 100 Hz.
The whole grid steps between two instants go to the FMU in one call (Plant.step_grid: the same
1 ms steps, up to GRID_BATCH at a time), and their states are then logged and watched in order.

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

from cosim.plant.fmu_plant import GRID_BATCH, GRID_STATE, Plant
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
            self._view = PlantView(log, plant.params, origin_ns=t0,
                                   angles_encoding=log.signal_encoding)
            self._show_at = self._view.show(t0, plant.state())

    def advance_to_grid(self, t_ns: int) -> None:
        """Step the FMU by whole grid steps up to ``t_ns`` (not beyond)."""
        self.advance(t_ns - t_ns % self.step_ns)

    def advance(self, t_ns: int) -> None:
        """Step the FMU to exactly ``t_ns``: whole grid steps, then the part step to t_ns."""
        if self.plant_ns >= t_ns:
            return
        if self.next_grid <= t_ns:
            self._grid_steps(t_ns)
        if self.plant_ns < t_ns:  # the part step to an instant between grid points
            self.plant.step_held(self.force, t_ns - self.plant_ns)
            self.plant_ns = t_ns

    def _grid_steps(self, t_ns: int) -> None:
        """The whole grid steps up to ``t_ns``, in batches of one foreign call each
        (Plant.step_grid); each state logged and watched as it was reached."""
        plant, log, observer, force, step = (self.plant, self._log, self._observer,
                                             self.force, self.step_ns)
        start = self.start_ns  # the observer gets plant time (since the plant's t = 0)
        states, limits = plant.grid_states, plant.grid_limits
        watched = log is not None or observer is not None
        while self.next_grid <= t_ns:
            grid = self.next_grid
            n = min((t_ns - grid) // step + 1, GRID_BATCH)
            done, error = plant.step_grid(force, grid - self.plant_ns, n)
            if watched:
                for k in range(done):
                    s = GRID_STATE(states, 48 * k)
                    if log is not None:
                        t_log = grid + self._offset
                        log.plant_state(t_log, s, force, limits[k] != 0)
                        view = self._view  # there whenever log is
                        if view is not None and t_log >= self._show_at:
                            self._show_at = view.show(t_log, s)
                    if observer is not None and self.stop_reason is None:
                        self.stop_reason = observer(grid - start, s)
                        if self.stop_reason is not None:
                            self.stop_ns = grid
                    grid += step
            else:
                grid += done * step
            if done:  # the steps taken, also when a later one failed (raised below)
                self.plant_ns, self.next_grid = grid - step, grid
                self.steps += done
            if error is not None:
                raise error
