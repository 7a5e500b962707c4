"""The plant linearized at the upright equilibrium, and the paper's printed version of it.

State x = [x, theta1, theta2, dx, dtheta1, dtheta2] (m, rad, m/s, rad/s), input u = F (N).
Linearizing M(q) q'' = rhs about q = 0 gives M0 q'' = G q + D q' + e1 F, so
A = [[0, I], [M0^-1 G, M0^-1 D]] and B = [0; M0^-1 e1].
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rig.plant_params import PlantParams

Matrix = NDArray[np.float64]


@dataclass(frozen=True)
class MassTerms:
    """Entries of the mass matrix at upright, named as the paper names them (p1..p5, M, Den)."""

    M: float
    p1: float
    p2: float
    p3: float
    p4: float
    p5: float

    @classmethod
    def of(cls, p: PlantParams) -> MassTerms:
        return cls(M=p.Mc + p.m1 + p.m2, p1=p.m1 * p.l1 + p.m2 * p.L1, p2=p.m2 * p.l2,
                   p3=p.m2 * p.L1 * p.l2, p4=p.J1 + p.m1 * p.l1**2 + p.m2 * p.L1**2,
                   p5=p.J2 + p.m2 * p.l2**2)

    @property
    def den(self) -> float:
        """Determinant of the upright mass matrix (the paper's Den)."""
        M, p1, p2, p3, p4, p5 = self.M, self.p1, self.p2, self.p3, self.p4, self.p5
        return M * p4 * p5 + 2 * p1 * p2 * p3 - p2 * p2 * p4 - M * p3 * p3 - p1 * p1 * p5

    def matrix(self) -> Matrix:
        return np.array([[self.M, self.p1, self.p2], [self.p1, self.p4, self.p3],
                         [self.p2, self.p3, self.p5]])


@dataclass(frozen=True)
class LinearModel:
    """Continuous-time x' = A x + B u at upright."""

    A: Matrix
    B: Matrix
    params: PlantParams

    @classmethod
    def upright(cls, p: PlantParams | None = None) -> LinearModel:
        p = p or PlantParams()
        mt = MassTerms.of(p)
        m0_inv = np.linalg.inv(mt.matrix())
        stiffness = np.diag([0.0, mt.p1 * p.g, mt.p2 * p.g])
        damping = np.array([[-p.f, 0.0, 0.0], [0.0, -(p.b1 + p.b2), p.b2], [0.0, p.b2, -p.b2]])
        A = np.zeros((6, 6))
        A[:3, 3:] = np.eye(3)
        A[3:, :3] = m0_inv @ stiffness
        A[3:, 3:] = m0_inv @ damping
        B = np.zeros((6, 1))
        B[3:, 0] = m0_inv[:, 0]
        return cls(A=A, B=B, params=p)

    def open_loop_eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of A, sorted by real part (rad/s); read-only, computed once (every
        candidate of a tuning places its poles against them)."""
        return self._eigenvalues

    @functools.cached_property
    def _eigenvalues(self) -> NDArray[np.complex128]:
        eig = np.linalg.eigvals(self.A).astype(np.complex128)
        eig = eig[np.lexsort((eig.imag, eig.real))]
        eig.flags.writeable = False
        return eig

    def controllability_rank(self) -> int:
        n = self.A.shape[0]
        blocks = [np.linalg.matrix_power(self.A, k) @ self.B for k in range(n)]
        return int(np.linalg.matrix_rank(np.hstack(blocks)))

    @property
    def is_controllable(self) -> bool:
        return self.controllability_rank() == self.A.shape[0]


# --- the paper's eq. 13 as printed ---------------------------------------------------------

PAPER_WRONG_ENTRIES = ("A43", "A54", "A62", "A64", "B51", "B61")


def paper_printed_entries(p: PlantParams) -> dict[str, float]:
    """A4x..A6x and B41..B61 exactly as the paper prints them, with the exact p1..p5.

    Six of them disagree with the linearization (see PAPER_WRONG_ENTRIES and docs/PHYSICS.md).
    """
    t = MassTerms.of(p)
    M, p1, p2, p3, p4, p5, den, g, f = t.M, t.p1, t.p2, t.p3, t.p4, t.p5, t.den, p.g, p.f
    return {
        "A42": (p2 * p3 - p1 * p5) * p1 * g / den,
        "A43": (p1 * p3 + p2 * p4) * p2 * g / den,
        "A44": -(p4 * p5 - p3 * p3) * f / den,
        "A52": (M * p5 - p2 * p2) * p1 * g / den,
        "A53": -(M * p3 - p1 * p2) * p2 * g / den,
        "A54": -(p1 * p5 - p2 * p3) * f / den,
        "A62": (M * p3 - p1 * p2) * p1 * g / den,
        "A63": (M * p4 - p1 * p1) * p2 * g / den,
        "A64": -(-p1 * p3 + p2 * p4) * f / den,
        "B41": (p4 * p5 - p3 * p3) / den,
        "B51": (p1 * p5 - p2 * p3) / den,
        "B61": (p1 * p3 + p2 * p4) / den,
    }


def paper_printed_model(p: PlantParams | None = None) -> LinearModel:
    """The paper's eq. 13 assembled from its printed entries (wrong signs included)."""
    p = p or PlantParams()
    e = paper_printed_entries(p)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    for row in (4, 5, 6):
        for col in (2, 3, 4):
            A[row - 1, col - 1] = e[f"A{row}{col}"]
    B = np.zeros((6, 1))
    for row in (4, 5, 6):
        B[row - 1, 0] = e[f"B{row}1"]
    return LinearModel(A=A, B=B, params=p)


def paper_half_length_p(m1: float, m2: float, L1: float, L2: float) -> dict[str, float]:
    """The paper's printed p1..p5 formulas, read with L as the HALF length of each rod."""
    return {"p1": (m1 + 2 * m2) * L1, "p2": m2 * L2, "p3": 2 * m2 * L1 * L2,
            "p4": (m1 + 4 * m2) * L1 * L2, "p5": m2 * L1 * L1}
