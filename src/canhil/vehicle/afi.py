"""The affine force-input (AFI) design model of the paper's Section 2, and its PI augmentation.

Input u = Fyf (front axle lateral force); the rear force is linearised with the local cornering stiffness
C̃r = C̃r0·(1 + λ·δ), |λ| ≤ 1. The uncertainty is exactly rank one: ΔA = λ·E·F with E = δ·C̃r0·[−1/m; lr/Iz]
and F = [1, −lr]/vx, so Lemma 1 needs one scalar per vertex instead of the paper's M = I₂.

The augmented state is ξ = [vy, r − r_d, ∫(r − r_d)] (n = 3). The paper's 4-state augmentation with ∫vy has
two integrators and one input and cannot be stabilised (see :func:`paper_augmentation`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from canhil.vehicle.params import VehicleParams

STATE = ("vy", "r_err", "int_r_err")


@dataclass(frozen=True)
class AfiModel:
    """ẋ = (A0 + λ·E·F) x + B·u + Bw·w, x = [vy, r]; the same for the augmented ξ with a trailing ``a``."""

    A0: np.ndarray  # 2×2 nominal
    B: np.ndarray  # 2×1, input Fyf in N
    E: np.ndarray  # 2×1, ΔA = λ·E·F
    F: np.ndarray  # 1×2
    Aa: np.ndarray  # 3×3 augmented nominal
    Ba: np.ndarray  # 3×1
    Ea: np.ndarray  # 3×1
    Fa: np.ndarray  # 1×3
    Bwa: np.ndarray  # 3×2 disturbance input [I2; 0] (no disturbance on the integrator)
    Ca: np.ndarray  # measured outputs of the SOF law: [r − r_d, ∫(r − r_d)]  (2×3)

    def A(self, lam: float) -> np.ndarray:
        return self.A0 + lam * (self.E @ self.F)

    def Aa_at(self, lam: float) -> np.ndarray:
        return self.Aa + lam * (self.Ea @ self.Fa)


def design_model(p: VehicleParams) -> AfiModel:
    cr = p.cr0
    A0 = np.array([
        [-cr / (p.m * p.vx), cr * p.lr / (p.m * p.vx) - p.vx],
        [cr * p.lr / (p.iz * p.vx), -cr * p.lr**2 / (p.iz * p.vx)],
    ])
    B = np.array([[1.0 / p.m], [p.lf / p.iz]])
    E = p.cr_uncertainty * cr * np.array([[-1.0 / p.m], [p.lr / p.iz]])
    F = np.array([[1.0, -p.lr]]) / p.vx
    Aa = np.zeros((3, 3))
    Aa[:2, :2] = A0
    Aa[2, 1] = 1.0
    Ba = np.vstack([B, [[0.0]]])
    Ea = np.vstack([E, [[0.0]]])
    Fa = np.hstack([F, [[0.0]]])
    Bwa = np.vstack([np.eye(2), np.zeros((1, 2))])
    Ca = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return AfiModel(A0, B, E, F, Aa, Ba, Ea, Fa, Bwa, Ca)


def paper_augmentation(p: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """The printed 4-state ξ = [vy, r − r_d, ∫vy, ∫(r − r_d)]: returned only so it can be shown unstabilisable."""
    m = design_model(p)
    A = np.zeros((4, 4))
    A[:2, :2] = m.A0
    A[2, 0] = 1.0
    A[3, 1] = 1.0
    B = np.vstack([m.B, np.zeros((2, 1))])
    return A, B
