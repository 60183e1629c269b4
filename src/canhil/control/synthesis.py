"""Robust H∞ synthesis: Theorem 1 (state feedback) and Theorem 2 (two-step static output feedback).

Procedure (the design notes' corrections applied):

1. γ² is minimised (it enters linearly) with the descriptor scalar κ line-searched on a log scale.
2. Step 1 (state feedback) gives X; step 2 restricts X̃ = U·XU·Uᵀ + R·XR·Rᵀ and Ỹ = Ȳ·Rᵀ with
   R = C† + U·L, L = U†XCᵀ(CXCᵀ)⁻¹, so that the output gain is K̃ = ȲK·XR⁻¹ and K = K̃·C.
3. The final gain is the minimum-γ gain itself (γ = γ_min at the best κ): no second SDP. A second solve at a
   backed-off γ that maximises an LMI margin is tempting (the gain at γ_min is loosely constrained), but with
   z = ξ the γ bound hardly depends on the gain, so such a step walks to the weakest gain the bound allows
   (about a quarter of the min-γ gain, slowest closed-loop pole near −0.03 s⁻¹) and the controller stops
   tracking. Performance, not margin, picks the gain; margins are verified afterwards on the loop that runs.

Every solve is re-checked in numpy (:func:`canhil.control.lmi.check_certificate`); a solver result whose
certificate fails counts as no result, and the next solver is tried. CVXOPT is tried first (the most
reliable here), with its LDL ("robust") KKT solver: with the default Cholesky one it failed on the output-feedback
step at most κ near the optimum, at other κ on other CPUs and releases, so that the "minimum-γ" gain was where
it happened not to fail (hinf-tracking: γ 15.85 at κ 0.0078, where γ 10.79, the state-feedback bound, is
reached at κ 0.032). Clarabel second (same γ, often "inaccurate" near the boundary). SCS is not used: it
returned violated LMIs on this problem.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from canhil.control.lmi import VERTICES, LmiPoint, check_certificate, saturation_matrix, vertex_matrix
from canhil.control.model import DesignPlant, require_stabilisable
from canhil.errors import DesignError, InputError

SOLVERS = ("CVXOPT", "CLARABEL")
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {"CVXOPT": {"kktsolver": "robust"}}  # see the module's docstring
STRICT = 1e-7  # "< 0" is posed as "⪯ −STRICT·I"; the numpy re-check then needs a negative largest eigenvalue
KAPPA_RANGE = (1e-4, 1.0)


@dataclass(frozen=True)
class LmiResult:
    """One certified SDP solution (numbers on the scaled plant: input u/u_max)."""

    point: LmiPoint
    K: np.ndarray  # 1×n, scaled input
    H: np.ndarray  # 1×n, auxiliary saturation gain
    kappa: float
    gamma: float
    solver: str
    certificate: dict[str, Any]

    @property
    def X(self) -> np.ndarray:
        return self.point.X


@dataclass(frozen=True)
class HinfDesign:
    """The outcome of :func:`design_hinf`: the final gain and how it was found."""

    K: np.ndarray  # 1×n in SI units (N per state unit): Fyf = K·ξ
    K_scaled: np.ndarray
    gamma: float  # γ the final gain is certified for: γ_min itself
    gamma_min: float  # minimal γ of the output-feedback step (of step 1 without output feedback)
    gamma_state_feedback: float  # minimal γ of step 1
    kappa: float
    rho: float
    tau_max: float
    u_max: float
    solver: str
    output_feedback: bool
    X: np.ndarray  # P⁻¹ of the final certificate, in the original state ξ
    certificate: dict[str, Any]
    point: LmiPoint  # the final certificate's variables, for the LMI on ``lmi_plant``
    lmi_plant: DesignPlant  # the plant as posed: input scaled by u_max, state ξ̂ = T⁻¹ξ
    sdp_count: int
    seconds: float
    kappa_search: list[dict[str, Any]] = field(default_factory=list)


def _validate(tau_max: float, u_max: float, rho: float) -> None:
    for name, value in (("tau_max", tau_max), ("u_max", u_max), ("rho", rho)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a positive number, got {value!r}")


class _Sdp:
    """One cvxpy problem minimising γ², compiled once and re-solved for other κ via a parameter.

    ``R`` None: full X (state feedback). Otherwise the two-step structure X̃ = U·XU·Uᵀ + R·XR·Rᵀ, Ỹ = Ȳ·Rᵀ.
    """

    def __init__(self, plant: DesignPlant, tau: float, rho: float, *, R: np.ndarray | None = None,
                 U: np.ndarray | None = None) -> None:
        import cvxpy as cp

        n = plant.n
        self.plant, self.tau, self.rho, self.R = plant, tau, rho, R
        if R is None:
            X = cp.Variable((n, n), symmetric=True)
            Y = {w: cp.Variable((1, n)) for w in VERTICES}
        else:
            xu = cp.Variable((U.shape[1], U.shape[1]), symmetric=True)
            xr = cp.Variable((R.shape[1], R.shape[1]), symmetric=True)
            X = U @ xu @ U.T + R @ xr @ R.T
            self.xr = xr
            self.ybar = {w: cp.Variable((1, R.shape[1])) for w in VERTICES}
            Y = {w: self.ybar[w] @ R.T for w in VERTICES}
        self.kappa = cp.Parameter(nonneg=True, value=1.0)
        self.g = cp.Variable()
        eps = {w: cp.Variable() for w in VERTICES}
        v = LmiPoint(X, cp.Variable((n, n), symmetric=True), cp.Variable((n, n)), cp.Variable((n, n)),
                     cp.Variable((n, n)), Y, eps, self.g)
        cons = [v.X >> STRICT * np.eye(n), v.Qb >> STRICT * np.eye(n)] + [eps[w] >= STRICT for w in VERTICES]
        for w in VERTICES:
            M = vertex_matrix(plant, v, w, self.kappa, tau, cp.bmat)
            cons.append(0.5 * (M + M.T) << -STRICT * np.eye(M.shape[0]))
        S = saturation_matrix(v, rho, cp.bmat)
        cons.append(0.5 * (S + S.T) << 0)
        self.v = v
        self.problem = cp.Problem(cp.Minimize(self.g), cons)

    def solve(self, kappa: float) -> LmiResult | None:
        """Solve at κ; None when no solver gives a certified solution."""
        import cvxpy as cp

        self.kappa.value = kappa
        for solver in SOLVERS:
            try:
                with warnings.catch_warnings():  # "may be inaccurate": the certificate check decides
                    warnings.simplefilter("ignore", UserWarning)
                    self.problem.solve(solver=solver, **SOLVER_OPTIONS.get(solver, {}))
            except (cp.error.SolverError, ArithmeticError):
                # CVXOPT can also stop with a bare ZeroDivisionError in its scaling update (seen for hinf-tracking
                # at tau = 35.09 ms), which cvxpy does not wrap: a failure of that solver, as a SolverError is
                continue
            if self.problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                continue
            result = self._certified(kappa, solver)
            if result is not None:
                return result
        return None

    def _certified(self, kappa: float, solver: str) -> LmiResult | None:
        v = self.v
        X = np.asarray(v.X.value, dtype=float)
        X = 0.5 * (X + X.T)
        if not np.all(np.isfinite(X)) or np.linalg.eigvalsh(X)[0] <= 0:
            return None
        if self.R is None:
            K = np.asarray(v.Y["K"].value) @ np.linalg.inv(X)
        else:  # K̃ = ȲK·XR⁻¹ acts on y = C·ξ; as a state gain K = K̃·C, so that K·X̃ = Ȳ_K·Rᵀ
            K = np.asarray(self.ybar["K"].value) @ np.linalg.inv(np.asarray(self.xr.value)) @ self.plant.C
        H = np.asarray(v.Y["H"].value) @ np.linalg.inv(X)
        # Re-check at the gains actually delivered: Y_W recomputed as W·X.
        point = LmiPoint(X, np.asarray(v.Qb.value), np.asarray(v.S1.value), np.asarray(v.S2.value),
                         np.asarray(v.S3.value), {"H": H @ X, "K": K @ X},
                         {w: float(v.eps[w].value) for w in VERTICES}, float(self.g.value))
        cert = check_certificate(self.plant, point, kappa=kappa, tau=self.tau, rho=self.rho)
        if not cert["ok"]:
            return None
        return LmiResult(point, K, H, kappa, math.sqrt(point.g), solver, cert)


def _search_kappa(sdp: _Sdp, bracket: tuple[float, float], points: int,
                  log: list[dict[str, Any]]) -> LmiResult | None:
    """Minimise γ over log κ: a grid of ``points``, then a bounded scalar search around the best grid point.

    The grid must be fine: near the largest feasible τ̄ only a narrow band of κ is feasible (at τ̄ = 0.11 s
    about κ ∈ [0.05, 0.09]), and an infeasible κ gives the scalar search nothing to follow.
    """
    from scipy.optimize import minimize_scalar

    best: LmiResult | None = None

    def gamma_at(log_k: float) -> float:
        nonlocal best
        res = sdp.solve(10.0**log_k)
        log.append({"kappa": 10.0**log_k, "gamma": None if res is None else res.gamma,
                    "step": "state" if sdp.R is None else "output"})
        if res is None:
            return 1e6
        if best is None or res.gamma < best.gamma:
            best = res
        return res.gamma

    lo, hi = math.log10(bracket[0]), math.log10(bracket[1])
    grid = np.linspace(lo, hi, points)
    values = [gamma_at(x) for x in grid]
    i = int(np.argmin(values))
    if values[i] >= 1e6:
        return None
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    minimize_scalar(gamma_at, bounds=(a, b), method="bounded", options={"xatol": 0.01})
    return best


def _two_step_basis(C: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """U (null-space basis of C) and R = C† + U·L, L = U†XCᵀ(CXCᵀ)⁻¹."""
    from scipy.linalg import null_space

    U = null_space(C)
    L = np.linalg.pinv(U) @ X @ C.T @ np.linalg.inv(C @ X @ C.T)
    return U, np.linalg.pinv(C) + U @ L


def design_hinf(plant: DesignPlant, *, tau_max: float, u_max: float, rho: float = 1.0,
                output_feedback: bool = True) -> HinfDesign:
    """The full design: κ search, step 1, step 2 (if ``output_feedback``); the gain is the minimum-γ one.

    Raises DesignError when the plant is not stabilisable or no certified solution exists at ``tau_max``.
    """
    _validate(tau_max, u_max, rho)
    require_stabilisable(plant.A0, plant.B)
    start = time.perf_counter()
    # Input scaled by u_max and, for a weighted performance output, state scaled so that z = ξ̂: every block
    # is then O(1) (Clarabel fails on the weighted problem otherwise). A change of state coordinates leaves
    # γ and feasibility unchanged.
    T = plant.output_scaling()
    Ti = np.linalg.inv(T)
    ps = plant.scaled(u_max).in_coordinates(T)
    log: list[dict[str, Any]] = []
    sf = _search_kappa(_Sdp(ps, tau_max, rho), KAPPA_RANGE, 13, log)
    if sf is None:
        raise DesignError(f"no certified design exists at tau_max = {tau_max:g} s (rho = {rho:g}): the LMIs "
                          f"are infeasible for every kappa in [{KAPPA_RANGE[0]:g}, {KAPPA_RANGE[1]:g}]; "
                          "try a smaller tau_max or rho")
    best = sf
    if output_feedback:
        U, R = _two_step_basis(ps.C, sf.X)
        bracket = (max(sf.kappa / 4, KAPPA_RANGE[0]), min(sf.kappa * 4, KAPPA_RANGE[1]))
        best = _search_kappa(_Sdp(ps, tau_max, rho, R=R, U=U), bracket, 5, log)
        if best is None:
            raise DesignError(f"the state-feedback step is feasible at tau_max = {tau_max:g} s (gamma = "
                              f"{sf.gamma:.4g}) but the output-feedback step is not")
    final = best
    K_scaled = final.K @ Ti
    return HinfDesign(
        K=K_scaled * u_max, K_scaled=K_scaled, gamma=final.gamma, gamma_min=best.gamma,
        gamma_state_feedback=sf.gamma, kappa=final.kappa, rho=rho, tau_max=tau_max, u_max=u_max,
        solver=final.solver, output_feedback=output_feedback, X=T @ final.X @ T.T,
        certificate=final.certificate, point=final.point, lmi_plant=ps,
        sdp_count=len(log), seconds=time.perf_counter() - start, kappa_search=log,
    )
