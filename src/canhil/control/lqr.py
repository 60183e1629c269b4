"""The LQR baselines ("Controller 2"): full state ξ = [vy, r − r_d, ∫(r − r_d)], nominal model only.

Two tunings share Bryson's state weights Q = diag(1/0.5², 1/(2°/s)², 1/(1°)²) on the input scaled by u_max:

* ``lqr``        R = 1: delay margin near 80 ms, does not oscillate with a 20 ms delay;
* ``lqr-paper``  R = 0.02 (anything below about 0.05 behaves alike): delay margin below 20 ms. This is the one
  that reproduces the paper's observation: with a 20 ms delay it falls into a ±u_max limit cycle (near 12 Hz
  with Fyf as a direct input; near 5 Hz in the loop the ECUs run, see :mod:`canhil.control.realloop`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from canhil.control.model import require_stabilisable
from canhil.errors import InputError

BRYSON_STATE_WEIGHTS = (1 / 0.5**2, 1 / math.radians(2.0) ** 2, 1 / math.radians(1.0) ** 2)
LQR_R = {"lqr": 1.0, "lqr-paper": 0.02}


@dataclass(frozen=True)
class LqrDesign:
    K: np.ndarray  # 1×n in SI units: Fyf = K·ξ
    K_scaled: np.ndarray
    Q: tuple[float, ...]
    R: float
    u_max: float


def design_lqr(A: np.ndarray, B: np.ndarray, *, u_max: float, R: float,
               Q: tuple[float, ...] = BRYSON_STATE_WEIGHTS) -> LqrDesign:
    """u/u_max = K_s·ξ minimising ∫ ξᵀQξ + R·(u/u_max)² on ξ̇ = Aξ + Bu (scipy's continuous ARE)."""
    from scipy.linalg import solve_continuous_are

    for name, value in (("u_max", u_max), ("R", R)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a positive number, got {value!r}")
    if len(Q) != A.shape[0] or not all(q > 0 for q in Q):
        raise InputError(f"Q must be {A.shape[0]} positive weights, got {Q!r}")
    require_stabilisable(A, B)
    Bs = B * u_max
    P = solve_continuous_are(A, Bs, np.diag(Q), np.array([[R]]))
    Ks = -(Bs.T @ P) / R
    return LqrDesign(K=Ks * u_max, K_scaled=Ks, Q=tuple(Q), R=R, u_max=u_max)
