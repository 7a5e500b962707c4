"""dipStepState (one foreign call per step) gives exactly what setFloat64/doStep/getFloat64 give."""

from __future__ import annotations

import math

import pytest

from cosim.plant.fmu_plant import Plant
from rig.errors import PlantError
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


def test_fast_step_reports_the_fmus_refusal() -> None:
    with Plant() as plant:
        plant.start(PlantParams(), (0.0,) * 6)
        with pytest.raises(PlantError, match="doStep failed"):
            plant.step_state(math.nan, 1_000_000)
