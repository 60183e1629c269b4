"""The tracking floor: the best yaw-rate tracking any controller could reach with |Fyf| ≤ u_max.

Full preview, no delay, no sensor: the whole manoeuvre's force history is chosen at once by an optimal-control
problem (cvxpy) on the single-track plant with Fyf as the input, the rear axle a Fiala tyre at its static load:

* RMS floor: minimise Σ (r_k − r_d,k)²;  peak floor: minimise max_k |r_k − r_d,k|  (two problems);
* subject to |Fyf_k| ≤ u_max, the force held over each step of DT.

The rear tyre force is nonlinear in the state, so the problem is solved by sequential convex programming: the
rear force is linearised around the previous iterate's slip (the linear-tyre solution first), with a trust
region on the rear slip, until the objective stops moving. The front tyre needs no model: Fyf is the input
and |Fyf| ≤ u_max (≤ μ·Fzf) is reachable by steering. A controller's error can only be above these numbers
(up to the sampling: the floor uses DT-held forces and r on the DT grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from canhil.vehicle.manoeuvres import Manoeuvre, yaw_rate_reference
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.tyre import make_tyre

DT = 0.01  # s, the controller period
SCP_ITERATIONS = 8
TRUST_SLIP = 0.02  # rad, trust region on the rear slip per SCP step
_REL_STOP = 1e-4


@dataclass(frozen=True)
class Floor:
    rms_deg_s: float
    peak_deg_s: float
    model: str
    iterations: int
    t: np.ndarray  # s, the RMS-optimal yaw rate on the DT grid (for the figures)
    r_deg_s: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {"rms_yaw_error_deg_s": self.rms_deg_s, "peak_yaw_error_deg_s": self.peak_deg_s,
                "model": self.model, "scp_iterations": self.iterations, "dt_s": DT}


def _reference(man: Manoeuvre, p: VehicleParams, n: int) -> np.ndarray:
    return np.array([yaw_rate_reference(man.steer(k * DT), man.speed(k * DT), p) for k in range(n + 1)])


def _solve(p: VehicleParams, rd: np.ndarray, u_max: float, peak: bool) -> tuple[float, int, np.ndarray]:
    """SCP on [vy, r] with Fyf the input; returns the optimal objective (deg/s: RMS or peak), the iterations
    and the optimal yaw rate (deg/s).

    The problem is compiled once; each SCP step only changes the parameters of the rear-force linearisation.
    """
    import cvxpy as cp

    rear = make_tyre(p.tyre_model, p.cr0, p.mu, p.fzr)
    n, vx = rd.size - 1, p.vx
    g0, c, a0 = (cp.Parameter(n + 1) for _ in range(3))
    vy, r, u = cp.Variable(n + 1), cp.Variable(n + 1), cp.Variable(n)
    alpha = (p.lr * r - vy) / vx  # rear slip (small angles)
    fyr = g0 + cp.multiply(c, alpha)  # F(α0) + C·(α − α0) with g0 = F(α0) − C·α0: parameters enter linearly
    fyr_mid = 0.5 * (fyr[:-1] + fyr[1:])  # trapezoidal (implicit) integration: stable, second order
    cons = [vy[0] == 0, r[0] == 0, cp.abs(u) <= u_max, cp.abs(alpha - a0) <= TRUST_SLIP,
            vy[1:] == vy[:-1] + DT * ((u + fyr_mid) / p.m - vx * 0.5 * (r[:-1] + r[1:])),
            r[1:] == r[:-1] + DT * (p.lf * u - p.lr * fyr_mid) / p.iz]
    err = (r - rd) * (180.0 / math.pi)  # deg/s: keeps the objective O(1) for the solver
    obj = cp.norm(err, "inf") if peak else cp.sum_squares(err) / (n + 1)
    prob = cp.Problem(cp.Minimize(obj), cons)
    alpha0, previous, value, it = np.zeros(n + 1), math.inf, math.inf, 0
    while it < SCP_ITERATIONS:
        it += 1
        slope = np.array([(rear.force(a + 1e-6) - rear.force(a - 1e-6)) / 2e-6 for a in alpha0])
        a0.value, c.value = alpha0, slope
        g0.value = np.array([rear.force(a) for a in alpha0]) - slope * alpha0
        prob.solve(solver=cp.CLARABEL)
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            raise RuntimeError(f"tracking floor: the convex subproblem is {prob.status}")
        alpha0, value = np.asarray(alpha.value, dtype=float), float(prob.value)
        if abs(previous - value) <= _REL_STOP * max(value, 1e-6):
            break
        previous = value
    best = value if peak else math.sqrt(max(value, 0.0))
    return best, it, np.degrees(np.asarray(r.value, dtype=float))


def tracking_floor(man: Manoeuvre, params: VehicleParams) -> Floor:
    """The RMS and peak floors of ``man`` under ``params`` (its u_max reading)."""
    p = man.params_for(params)
    n = int(round(man.duration / DT))
    rd = _reference(man, p, n)
    rms, it1, r = _solve(p, rd, p.u_max, peak=False)
    peak, it2, _ = _solve(p, rd, p.u_max, peak=True)
    return Floor(rms, peak, f"single track, Fyf input, {p.tyre_model} rear tyre (SCP), full preview",
                 max(it1, it2), DT * np.arange(n + 1), r)
