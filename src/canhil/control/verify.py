"""Independent verification of a gain: nothing here uses the LMIs or the solver.

For each λ on a grid in [−1, 1] (the rank-one stiffness uncertainty A(λ) = A0 + λ·E·F):

* the delay-free closed loop A(λ) + B·K must be Hurwitz;
* the delay margin is the smallest delay at which a root of det(sI − A − BK·e^{−sτ}) reaches the imaginary
  axis: at each gain crossover ω_c of the loop L(s) = −K(sI − A)⁻¹B (|L(jω_c)| = 1) that delay is
  ((∠L(jω_c) + π) mod 2π)/ω_c, and the margin is the least of them;
* a DDE spectral check at τ̄ itself: the rightmost characteristic roots of ξ̇ = Aξ + BKξ(t − τ̄), from a
  Chebyshev collocation of the solution operator's generator, polished by Newton on the characteristic
  equation. This is hand-written because neither scipy nor cvxpy computes DDE spectra; it is a second,
  independent route to the same stability verdict.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

N_LAMBDA = 21  # λ grid in [−1, 1] (includes −1, 0, 1)
_CHEB_NODES = 24


def closed_loop_poles(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> np.ndarray:
    return np.linalg.eigvals(A + B @ np.atleast_2d(K))


def _loop(A: np.ndarray, B: np.ndarray, K: np.ndarray, w: np.ndarray) -> np.ndarray:
    """L(jω) = −K(jωI − A)⁻¹B for every ω (via the eigen-decomposition: A is small and diagonalisable)."""
    lam, V = np.linalg.eig(A)
    left = (np.atleast_2d(K) @ V).ravel()
    right = np.linalg.solve(V, B).ravel()
    return -np.sum(left * right / (1j * w[:, None] - lam[None, :]), axis=1)


def gain_crossovers(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> list[float]:
    """All ω > 0 with |L(jω)| = 1, bracketed on a dense log grid and refined by Brent's method."""
    from scipy.optimize import brentq

    w = np.logspace(-4, 5, 4000)
    f = np.log(np.abs(_loop(A, B, K, w)))
    roots = []
    for i in np.nonzero(np.sign(f[:-1]) != np.sign(f[1:]))[0]:
        g = lambda x: math.log(abs(_loop(A, B, K, np.array([x]))[0]))  # noqa: E731
        roots.append(brentq(g, w[i], w[i + 1], xtol=1e-12, rtol=1e-12))
    return roots


def delay_margin(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> dict[str, Any]:
    """Delay margin (s), its crossover frequency and phase margin; 0 if the delay-free loop is unstable."""
    if closed_loop_poles(A, B, K).real.max() >= 0:
        return {"delay_margin_s": 0.0, "crossover_rad_s": None, "phase_margin_deg": None}
    best = {"delay_margin_s": math.inf, "crossover_rad_s": None, "phase_margin_deg": None}
    for wc in gain_crossovers(A, B, K):
        pm = (np.angle(_loop(A, B, K, np.array([wc]))[0]) + math.pi) % (2 * math.pi)
        if pm / wc < best["delay_margin_s"]:
            best = {"delay_margin_s": pm / wc, "crossover_rad_s": wc, "phase_margin_deg": math.degrees(pm)}
    return best


def dde_rightmost_root(A: np.ndarray, Ad: np.ndarray, tau: float) -> complex:
    """Rightmost root of det(sI − A − Ad·e^{−sτ}) = 0 (τ > 0), collocation then Newton polishing."""
    n = A.shape[0]
    N = _CHEB_NODES
    x = np.cos(np.pi * np.arange(N + 1) / N)  # Chebyshev points, x0 = 1 ↔ θ = 0, xN = −1 ↔ θ = −τ
    c = np.r_[2.0, np.ones(N - 1), 2.0] * (-1.0) ** np.arange(N + 1)
    dX = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (dX + np.eye(N + 1))
    D -= np.diag(D.sum(axis=1))
    D *= 2.0 / tau  # d/dθ with θ = τ(x − 1)/2
    G = np.kron(D, np.eye(n))
    G[:n, :] = 0.0
    G[:n, :n] = A
    G[:n, -n:] = Ad
    candidates = sorted(np.linalg.eigvals(G), key=lambda s: -s.real)[: 4 * n]
    # Newton can stall away from a root (a spurious collocation eigenvalue, a flat determinant): keep only
    # the polished points that satisfy the characteristic equation; none doing so keeps the collocation's own.
    roots = [r for r in (_newton(A, Ad, tau, s) for s in candidates) if _is_root(A, Ad, tau, r)]
    return max(roots or candidates, key=lambda s: s.real)


def _is_root(A: np.ndarray, Ad: np.ndarray, tau: float, s: complex) -> bool:
    """σ_min(sI − A − Ad·e^{−sτ}) is zero up to round-off relative to the matrix's size."""
    M = s * np.eye(A.shape[0]) - A - Ad * np.exp(-s * tau)
    sv = np.linalg.svd(M, compute_uv=False)
    return bool(np.isfinite(sv).all() and sv[-1] <= 1e-9 * max(1.0, sv[0]))


def _newton(A: np.ndarray, Ad: np.ndarray, tau: float, s: complex) -> complex:
    """Newton on f(s) = det M(s): s ← s − 1/tr(M⁻¹M'), M = sI − A − Ad·e^{−sτ}."""
    n = A.shape[0]
    for _ in range(30):
        e = np.exp(-s * tau)
        M = s * np.eye(n) - A - Ad * e
        dM = np.eye(n) + tau * Ad * e
        try:
            step = 1.0 / np.trace(np.linalg.solve(M, dM))
        except np.linalg.LinAlgError:
            break
        s -= step
        if abs(step) < 1e-12 * max(1.0, abs(s)):
            break
    return complex(s)


def verify_gain(A0: np.ndarray, B: np.ndarray, E: np.ndarray, F: np.ndarray, K: np.ndarray, *,
                tau_max: float, n_lambda: int = N_LAMBDA) -> dict[str, Any]:
    """Per-λ poles, delay margin and DDE root at τ̄, and the worst over λ; ``ok``: stable up to τ̄ for all λ."""
    K = np.atleast_2d(np.asarray(K, dtype=float))
    rows = []
    for lam in np.linspace(-1.0, 1.0, n_lambda):
        A = A0 + lam * (E @ F)
        poles = closed_loop_poles(A, B, K)
        dm = delay_margin(A, B, K)
        root = dde_rightmost_root(A, B @ K, tau_max) if tau_max > 0 else complex(poles.real.max())
        rows.append({
            "lambda": float(lam),
            "max_pole_real": float(poles.real.max()),
            **dm,
            "dde_max_real_at_tau": float(root.real),
            "dde_freq_hz_at_tau": float(abs(root.imag) / (2 * math.pi)),
        })
    margin = min(r["delay_margin_s"] for r in rows)
    ok = all(r["max_pole_real"] < 0 and r["dde_max_real_at_tau"] < 0 for r in rows) and margin >= tau_max
    return {
        "ok": bool(ok),
        "tau_max": tau_max,
        "delay_margin_s": margin,
        "max_pole_real": max(r["max_pole_real"] for r in rows),
        "dde_max_real_at_tau": max(r["dde_max_real_at_tau"] for r in rows),
        "per_lambda": rows,
    }


def ellipsoid_extent(X: np.ndarray, rho: float) -> dict[str, Any]:
    """Ω(P, ρ) = {ξᵀX⁻¹ξ ≤ ρ}: the largest |ξ_i| inside it (√(ρ·X_ii)) and its semi-axes √(ρ·eig X)."""
    X = np.asarray(X, dtype=float)
    return {
        "half_width": [float(math.sqrt(rho * X[i, i])) for i in range(X.shape[0])],
        "semi_axes": [float(math.sqrt(rho * e)) for e in np.linalg.eigvalsh(X)],
    }
