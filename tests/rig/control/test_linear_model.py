"""The linear model against the FMU itself, and the paper's printed model against both."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, logm

from cosim.plant.fmu_plant import Plant
from rig.control.linear_model import (
    PAPER_WRONG_ENTRIES,
    LinearModel,
    MassTerms,
    paper_half_length_p,
    paper_printed_entries,
)
from rig.plant_params import PlantParams

FRICTION = PlantParams(f=0.3, b1=0.02, b2=0.01)  # nonzero so the damping entries are tested


def fmu_jacobian(plant: Plant, params: PlantParams, h: float = 1e-3,
                 eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """A and B of the FMU at upright, from central differences of its one-step flow map.

    The flow map over h is Phi = e^{A h} and Gamma = int_0^h e^{A s} ds B; A = logm(Phi) / h,
    B from Gamma. The FMU's RK6 error over h is far below the tolerance asked of this.
    """
    def flow(x0: np.ndarray, force: float) -> np.ndarray:
        plant.start(params, tuple(x0))
        plant.step(force)
        return np.array(plant.state())

    phi = np.column_stack([(flow(eps * e, 0.0) - flow(-eps * e, 0.0)) / (2 * eps)
                           for e in np.eye(6)])
    gamma = (flow(np.zeros(6), eps) - flow(np.zeros(6), -eps)) / (2 * eps)
    A = np.real(logm(phi)) / h
    # int_0^h e^{A s} ds from the augmented exponential with an identity input block
    aug = np.zeros((12, 12))
    aug[:6, :6] = A
    aug[:6, 6:] = np.eye(6)
    integral = expm(aug * h)[:6, 6:]
    B = np.linalg.solve(integral, gamma)
    return A, B.reshape(6, 1)


def test_fmu_jacobian_matches_the_analytic_linearization(fmu_paths) -> None:
    with Plant(fmu_paths[2]) as plant:
        A_fd, B_fd = fmu_jacobian(plant, FRICTION)
    model = LinearModel.upright(FRICTION)
    # Measured (central differences, eps = 1e-6, over one 1 ms step): A within 3.0e-12 of its
    # largest entry and 9.3e-12 relative on its nonzero entries; B within 2.7e-13 of its
    # largest entry and 1.4e-12 relative. The bounds leave a 10x margin or more.
    scale_a, scale_b = np.abs(model.A).max(), np.abs(model.B).max()
    assert np.max(np.abs(A_fd - model.A)) < 1e-10 * scale_a
    assert np.max(np.abs(B_fd - model.B)) < 1e-11 * scale_b
    nonzero = np.abs(model.A) > 1e-9
    assert np.max(np.abs(A_fd[nonzero] / model.A[nonzero] - 1)) < 1e-10
    nonzero_b = np.abs(model.B) > 1e-9
    assert np.max(np.abs(B_fd[nonzero_b] / model.B[nonzero_b] - 1)) < 2e-11


def test_open_loop_eigenvalues_of_the_default_plant() -> None:
    eig = LinearModel.upright().open_loop_eigenvalues()
    assert np.allclose(np.sort(np.abs(eig.real)), [0, 0, 4.10, 4.10, 10.39, 10.39], atol=6e-3)
    assert np.allclose(eig.imag, 0)
    assert LinearModel.upright().is_controllable


def test_paper_p_formulas_are_the_half_length_reading_for_p1_to_p3() -> None:
    m1, m2, h1, h2 = 0.5, 0.75, 0.25, 0.375  # half lengths of the default rods
    printed = paper_half_length_p(m1, m2, h1, h2)
    exact = MassTerms.of(PlantParams.uniform_rods(Mc=1.5, m1=m1, m2=m2, L1=2 * h1, L2=2 * h2))
    for name in ("p1", "p2", "p3"):
        assert printed[name] == pytest.approx(getattr(exact, name), rel=1e-12), name
    # the printed p4 and p5 are garbled: uniform rods need (4/3 m1 + 4 m2) L1^2, 4/3 m2 L2^2
    assert exact.p4 == pytest.approx((4 / 3 * m1 + 4 * m2) * h1**2)
    assert exact.p5 == pytest.approx(4 / 3 * m2 * h2**2)
    assert printed["p4"] != pytest.approx(exact.p4, rel=1e-3)
    assert printed["p5"] != pytest.approx(exact.p5, rel=1e-3)


def test_paper_printed_entries_wrong_exactly_where_named() -> None:
    model = LinearModel.upright(FRICTION)
    wrong = []
    for name, value in paper_printed_entries(FRICTION).items():
        row, col = int(name[1]), int(name[2])
        exact = model.A[row - 1, col - 1] if name[0] == "A" else model.B[row - 1, 0]
        if not np.isclose(value, exact, rtol=1e-12, atol=0):
            wrong.append(name)
    assert tuple(sorted(wrong)) == PAPER_WRONG_ENTRIES
    # and of those, four are pure sign errors
    e = paper_printed_entries(FRICTION)
    for name in ("A54", "A62", "A64", "B51"):
        row, col = int(name[1]), int(name[2])
        exact = model.A[row - 1, col - 1] if name[0] == "A" else model.B[row - 1, 0]
        assert e[name] == pytest.approx(-exact, rel=1e-12)
