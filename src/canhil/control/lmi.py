"""Theorem 1's LMI (congruence-transformed, corrected as the design notes say), written once for two uses.

The same functions assemble the blocks from cvxpy expressions (to pose the SDP) and from numpy arrays (to
re-check the solution), so the certificate check evaluates exactly the inequality that was posed, at the
numbers the solver returned, without trusting the solver's own status.

Decision variables (X = P⁻¹ after the congruence with diag(X, X, X, I, …)):
X, Q̄ ≻ 0, free-weighting S̄1, S̄2, S̄3, the vertex gains Y_W = W·X for W ∈ {H, K}, one Lemma-1 scalar ε_W per
vertex and g = γ². The descriptor multipliers are T1 = P, T2 = κ·P (κ line-searched). For the vertex W the
matrix below must be negative definite, with rows/columns [ξ, ξ(t−τ), ξ̇, w, z, Schur(S), Schur(ΔA)]:

    [ A0X+XA0ᵀ+S̄1+S̄1ᵀ   BY−S̄1+S̄2ᵀ   κXA0ᵀ+S̄3ᵀ   Bw    XCzᵀ   τ̄S̄1   XFᵀ   εE  ]
    [        ∗           −S̄2−S̄2ᵀ    κ(BY)ᵀ−S̄3ᵀ   0      0     τ̄S̄2    0     0   ]
    [        ∗              ∗        τ̄Q̄−2κX     κBw     0     τ̄S̄3    0    εκE  ]
    [        ∗              ∗           ∗       −gI      0      0      0     0   ]
    [        ∗              ∗           ∗        ∗      −I      0      0     0   ]
    [        ∗              ∗           ∗        ∗       ∗    −τ̄Q̄     0     0   ]
    [        ∗              ∗           ∗        ∗       ∗      ∗     −ε     0   ]
    [        ∗              ∗           ∗        ∗       ∗      ∗      ∗    −ε   ]

(the τ̄S̄/−τ̄Q̄ column is the Schur complement of τ̄·S̄Q̄⁻¹S̄ᵀ, scaled by τ̄ so that τ̄ enters affinely; the last
two are Lemma 1 for ΔA = λ·E·F). The ellipsoid Ω(P, ρ) = {ξᵀPξ ≤ ρ} lies where |Hξ| ≤ 1 (input scaled by
u_max) iff [[−1/ρ, Y_H], [Y_Hᵀ, −X]] ⪯ 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from canhil.control.model import DesignPlant

VERTICES = ("H", "K")


@dataclass
class LmiPoint:
    """The decision variables: numpy arrays (a solution) or cvxpy expressions (the problem)."""

    X: Any
    Qb: Any
    S1: Any
    S2: Any
    S3: Any
    Y: dict[str, Any]  # vertex name → 1×n row, Y_W = W·X
    eps: dict[str, Any]  # vertex name → scalar ε_W > 0
    g: Any  # γ²


def vertex_matrix(p: DesignPlant, v: LmiPoint, vertex: str, kappa: Any, tau: Any,
                  bmat: Callable[[list[list[Any]]], Any]) -> Any:
    """The (unsymmetrised) block matrix of the module docstring for one saturation vertex."""
    n, nw, nz = p.n, p.Bw.shape[1], p.Cz.shape[0]
    z = np.zeros
    BY = p.B @ v.Y[vertex]
    eps = v.eps[vertex]
    X, S1, S2, S3 = v.X, v.S1, v.S2, v.S3
    r1 = [p.A0 @ X + X @ p.A0.T + S1 + S1.T, BY - S1 + S2.T, kappa * (X @ p.A0.T) + S3.T, p.Bw,
          X @ p.Cz.T, tau * S1, X @ p.F.T, eps * p.E]
    r2 = [BY.T - S1.T + S2, -S2 - S2.T, kappa * BY.T - S3.T, z((n, nw)), z((n, nz)), tau * S2, z((n, 1)),
          z((n, 1))]
    r3 = [kappa * (p.A0 @ X) + S3, kappa * BY - S3, tau * v.Qb - 2 * kappa * X, kappa * p.Bw, z((n, nz)),
          tau * S3, z((n, 1)), (kappa * eps) * p.E]
    r4 = [p.Bw.T, z((nw, n)), kappa * p.Bw.T, -v.g * np.eye(nw), z((nw, nz)), z((nw, n)), z((nw, 1)),
          z((nw, 1))]
    r5 = [p.Cz @ X, z((nz, n)), z((nz, n)), z((nz, nw)), -np.eye(nz), z((nz, n)), z((nz, 1)), z((nz, 1))]
    r6 = [tau * S1.T, tau * S2.T, tau * S3.T, z((n, nw)), z((n, nz)), -tau * v.Qb, z((n, 1)), z((n, 1))]
    r7 = [p.F @ X, z((1, n)), z((1, n)), z((1, nw)), z((1, nz)), z((1, n)), -eps * np.eye(1), z((1, 1))]
    r8 = [eps * p.E.T, z((1, n)), (kappa * eps) * p.E.T, z((1, nw)), z((1, nz)), z((1, n)), z((1, 1)),
          -eps * np.eye(1)]
    return bmat([r1, r2, r3, r4, r5, r6, r7, r8])


def saturation_matrix(v: LmiPoint, rho: float, bmat: Callable[[list[list[Any]]], Any]) -> Any:
    """Ω(P, ρ) ⊂ L(H) on the scaled input: must be negative semidefinite."""
    Y = v.Y["H"]
    return bmat([[-np.eye(1) / rho, Y], [Y.T, -v.X]])


def _max_eig(M: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1])


def check_certificate(p: DesignPlant, v: LmiPoint, *, kappa: float, tau: float, rho: float) -> dict[str, Any]:
    """Re-evaluate every LMI at a numeric solution (numpy only); ``ok`` is False if any inequality fails.

    ``p`` is the scaled plant the SDP was posed on. Strict inequalities must hold with a negative largest
    eigenvalue; the saturation inequality is non-strict and gets a round-off allowance of 1e-9.
    """
    vertices = {w: _max_eig(vertex_matrix(p, v, w, kappa, tau, np.block)) for w in VERTICES}
    saturation = _max_eig(saturation_matrix(v, rho, np.block))
    x_min = float(np.linalg.eigvalsh(v.X)[0])
    q_min = float(np.linalg.eigvalsh(v.Qb)[0])
    eps = {w: float(v.eps[w]) for w in VERTICES}
    ok = (all(val < 0 for val in vertices.values()) and saturation <= 1e-9 and x_min > 0 and q_min > 0
          and all(e > 0 for e in eps.values()))
    return {"ok": bool(ok), "vertex_max_eig": vertices, "saturation_max_eig": saturation,
            "X_min_eig": x_min, "Q_min_eig": q_min, "eps": eps, "gamma": float(np.sqrt(v.g))}
