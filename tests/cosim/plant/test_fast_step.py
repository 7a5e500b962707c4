"""dipStepState (one foreign call per step) and dipStepGrid (several steps per call) give
exactly what setFloat64/doStep/getFloat64 give."""

from __future__ import annotations

import math
from functools import partial

import pytest

from cosim.plant.fmu_plant import GRID_BATCH, GRID_STATE, Plant
from rig.errors import ConfigError, PlantError
from rig.plant_params import PlantParams


@pytest.mark.parametrize("version", [2, 3])
def test_fast_step_is_bit_identical_to_the_fmi_path(version: int) -> None:
    fast, slow = Plant(fmi_version=version), Plant(fmi_version=version)  # type: ignore[arg-type]
    try:
        assert fast._step_fast is not None
        slow._step_fast = None
        x0 = (0.1, 0.05, -0.04, 0.0, 0.2, -0.1)
        for plant in (fast, slow):
            plant.start(PlantParams(), x0)
        for k in range(600):
            force = 0.0 if k % 7 == 0 else -0.0 if k % 11 == 0 else math.sin(k) * 8
            dt = 1_000_000 if k % 3 else 370_000
            if k % 5 == 0:
                fast.step_held(force, dt)
                slow.step_held(force, dt)
                assert fast.state() == slow.state()
            else:
                assert fast.step_state(force, dt) == slow.step_state(force, dt)
            assert fast.at_limit() == slow.at_limit() and fast.time_ns == slow.time_ns
    finally:
        fast.close()
        slow.close()


@pytest.mark.parametrize("native", [True, False], ids=["fmucall", "ctypes"])
def test_fast_step_reports_the_fmus_refusal(native: bool) -> None:
    with Plant() as plant:
        plant._bind_fast_path(native=native)
        plant.start(PlantParams(), (0.0,) * 6)
        with pytest.raises(PlantError, match="doStep failed"):
            plant.step_state(math.nan, 1_000_000)


@pytest.mark.parametrize("version", [2, 3])
def test_grid_steps_in_one_call_are_the_single_steps(version: int) -> None:
    """dipStepGrid (Plant.step_grid) against step_state one step at a time, and against the
    FMI way (an FMU without it): every state, every at_limit, the time; the cart is driven
    into its end stop and back so at_limit changes within batches."""
    grid, by_ctypes, single, fmi = (Plant(fmi_version=version)  # type: ignore[arg-type]
                                    for _ in range(4))
    try:
        assert grid._step_grid is not None
        by_ctypes._bind_fast_path(native=False)  # the same calls through ctypes
        fmi._step_grid = fmi._step_fast = None
        params = PlantParams(track_limit=0.05)
        x0 = (0.0, 0.03, -0.02, 0.0, 0.1, 0.0)
        for plant in (grid, by_ctypes, single, fmi):
            plant.start(params, x0)
        limits_seen = set()
        for k in range(300):
            force = 40.0 * math.sin(k / 9) if k % 13 else 0.0
            first = 1_000_000 if k % 4 else 420_000  # from a part step's end to the grid
            n = 1 + k % 9 if k != 7 else GRID_BATCH
            for plant in (grid, by_ctypes, fmi):
                assert plant.step_grid(force, first, n) == (n, None)
            for j in range(n):
                state = single.step_state(force, first if j == 0 else 1_000_000)
                limit = single.at_limit()
                limits_seen.add(limit)
                for plant in (grid, by_ctypes, fmi):
                    assert GRID_STATE(plant.grid_states, 48 * j) == state
                    assert bool(plant.grid_limits[j]) == limit
            assert grid.time_ns == by_ctypes.time_ns == single.time_ns == fmi.time_ns
            assert grid.state() == by_ctypes.state() == single.state() == fmi.state()
            assert grid.at_limit() == single.at_limit()
        assert limits_seen == {False, True}
    finally:
        for plant in (grid, by_ctypes, single, fmi):
            plant.close()


@pytest.mark.parametrize("native", [True, False], ids=["fmucall", "ctypes"])
def test_grid_steps_report_the_step_the_fmu_refused(native: bool) -> None:
    with Plant() as plant:
        plant._bind_fast_path(native=native)
        plant.start(PlantParams(), (0.0,) * 6)
        assert plant.step_grid(0.0, 1_000_000, 3) == (3, None)
        done, error = plant.step_grid(math.nan, 1_000_000, 4)
        assert done == 0 and isinstance(error, PlantError)
        assert "doStep failed at t=0.003000 s" in str(error)
        assert plant.time_ns == 3_000_000
        with pytest.raises(ConfigError):
            plant.step_grid(0.0, 1_000_000, GRID_BATCH + 1)


def test_the_compiled_build_brings_the_fast_calls_without_ctypes() -> None:
    """With the compiled hot path in use, the plant calls the FMU through cosim.plant._fmucall
    (the tests above hold it to the ctypes calls); plain Python takes the ctypes way."""
    from rig import compiled

    with Plant() as plant:
        native = compiled.active() is not None and "cosim.plant._fmucall" in \
            compiled.compiled_modules()
        assert isinstance(plant._step_grid, partial) == native
        assert isinstance(plant._step_fast, partial) == native
