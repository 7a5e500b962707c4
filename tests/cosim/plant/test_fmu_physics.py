"""The plant FMU against the independent sympy/solve_ivp reference (tests/reference_dynamics).

Tolerances are what the FMU achieves with a margin, the measured value beside each (gcc -O2,
x86-64; both FMI versions give the same numbers). The reference (DOP853, rtol = atol = 1e-12)
is the larger part of the angle differences.
"""

from __future__ import annotations

import math

import numpy as np
import reference_dynamics as ref

from cosim.plant.fmu_plant import Plant
from rig.plant_params import PlantParams

DEG = math.pi / 180
FREE_TRACK = PlantParams(track_limit=100.0)  # no end stop in reach: pure dynamics


def run_fmu(plant: Plant, params: PlantParams, x0: np.ndarray, force, n_steps: int) -> np.ndarray:
    plant.start(params, x0)
    out = [plant.state()]
    for k in range(n_steps):
        plant.step(force(k * plant.step_ns * 1e-9) if force else 0.0)
        out.append(plant.state())
    return np.array(out)


def test_fall_from_three_degrees_matches_reference(plant: Plant) -> None:
    x0 = np.array([0.0, 3 * DEG, 3 * DEG, 0.0, 0.0, 0.0])
    fmu = run_fmu(plant, FREE_TRACK, x0, None, 500)
    expected = ref.simulate(x0, FREE_TRACK, None, 1e-3, 500)
    assert np.max(np.abs(fmu[:, 1:3] - expected[:, 1:3])) < 1e-10  # rad; measured 3.0e-12
    assert abs(fmu[-1, 1]) > 10 * DEG  # it really fell: the comparison covers the fall


def test_hanging_swing_for_ten_seconds_matches_reference(plant: Plant) -> None:
    x0 = np.array([0.0, math.pi + 4 * DEG, math.pi - 3 * DEG, 0.0, 0.0, 0.0])
    fmu = run_fmu(plant, FREE_TRACK, x0, None, 10_000)
    expected = ref.simulate(x0, FREE_TRACK, None, 1e-3, 10_000)
    assert np.max(np.abs(fmu[:, 1:3] - expected[:, 1:3])) < 1e-10  # rad; measured 3.0e-12


def step_then_sine(t: float) -> float:
    """2 N for the first second, then 3 N at 1.5 Hz."""
    return 2.0 if t < 1.0 else 3.0 * math.sin(2 * math.pi * 1.5 * t)


def test_forced_motion_matches_reference(fmu_paths) -> None:
    params = PlantParams(track_limit=100.0, f=0.2, b1=0.01, b2=0.005)
    x0 = np.array([0.0, math.pi + 2 * DEG, math.pi, 0.0, 0.0, 0.0])
    with Plant(fmu_paths[2], step_ns=10_000_000) as p2, \
            Plant(fmu_paths[3], step_ns=10_000_000) as p3:
        expected = ref.simulate(x0, params, step_then_sine, 1e-2, 1000)
        for plant in (p2, p3):
            fmu = run_fmu(plant, params, x0, step_then_sine, 1000)
            assert np.max(np.abs(fmu[:, 1:3] - expected[:, 1:3])) < 1e-11  # rad; measured 8.9e-13
            assert np.max(np.abs(fmu[:, 0] - expected[:, 0])) < 5e-12  # m; measured 3.5e-13
    assert np.ptp(expected[:, 0]) > 0.05  # the force really moved the cart


def test_energy_is_conserved_without_friction(plant: Plant) -> None:
    x0 = np.array([0.0, 3 * DEG, 3 * DEG, 0.0, 0.0, 0.0])
    fmu = run_fmu(plant, FREE_TRACK, x0, None, 10_000)
    energies = np.array([ref.energy(s, FREE_TRACK) for s in fmu[::10]])
    drift = np.max(np.abs(energies - energies[0])) / abs(energies[0])
    assert drift < 1e-9  # relative; measured 8.3e-11 (RK6, 1 ms sub-steps, 10 s)
    assert np.max(np.abs(fmu[:, 5])) > 5.0  # it fell and swung hard, not a trivial case


def test_friction_dissipates_energy(plant: Plant) -> None:
    params = PlantParams(track_limit=100.0, f=0.5, b1=0.02, b2=0.02)
    x0 = np.array([0.0, math.pi + 10 * DEG, math.pi + 10 * DEG, 0.0, 0.0, 0.0])
    fmu = run_fmu(plant, params, x0, None, 5000)
    e = np.array([ref.energy(s, params) for s in fmu[::100]])
    expected = ref.simulate(x0, params, None, 1e-3, 5000)
    e_ref = np.array([ref.energy(s, params) for s in expected[::100]])
    assert np.max(np.abs(e - e_ref)) < 1e-11  # J; measured 6.4e-13
    # every 0.1 s loses energy (measured at least 3.3e-5 J), 0.057 J in all
    assert np.all(np.diff(e) < -1e-5) and e[-1] < e[0] - 0.05
