"""The loop the ECUs really run, linearised: its delay margin and crossover, for every rear-stiffness λ.

The AFI design model treats Fyf as the input. The ECUs run more, and all of it costs phase:

* the plant with the front axle too: Fyf = Cf·(δ − (vy + lf·r)/vx), Fyr = Cr(λ)·(lr·r − vy)/vx (linear tyres
  at straight running), and the steering actuator δ̇ = (δ_cmd − δ)/T_act (its rate limit does not act on small
  signals and is left out);
* the controller in discrete time at its period T: the law's integral by forward sums, then the inner loop the
  file selects — eq. (49) PI on the force error (its own forward-sum integral) or the tyre inversion
  δ_cmd = Fyf_demand/Cf + (vy + lf·r)/vx — exactly as :class:`canhil.control.law.PiLaw` and
  :mod:`canhil.control.inner` compute them;
* the measurements and the command over CAN: every sample the controller uses (r, Fyf, vy, sampled together)
  is taken at t_k, and the command computed from it takes effect a loop delay τ later and is held for one period
  (the zero-order hold). τ is what the vehicle ECU measures and :mod:`canhil.ecu.budget` bounds.

With τ = d·T + f (0 ≤ f < T) the loop is a linear discrete-time system at the sampling instants (the plant
discretised exactly, the command switching at t_k + f; Åström & Wittenmark's delayed hold), and it is stable iff
the spectral radius of its transition matrix is below 1. The **loop-delay margin** is the smallest τ at which it
reaches 1; the critical eigenvalue e^{jθ} there gives the crossover frequency θ/(2πT) at which the loop would
ring. The hold adds on average half a period of delay, so the **effective delay margin** reported beside the AFI
one (a pure delay on a continuous loop) is loop-delay margin + T/2, and a bus is covered when
effective margin ≥ its worst-case loop delay + T/2, i.e. when the loop-delay margin covers the bus.

This module takes plain numbers (control does not import the vehicle model); the caller passes the vehicle
parameters of the controller file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from canhil.errors import InputError

N_LAMBDA = 21  # the same λ grid as the AFI verification
SCAN_STEP_S = 0.5e-3  # the first unstable delay is bracketed on this grid, then bisected
SCAN_LIMIT_S = 0.5  # a loop still stable at this loop delay is reported as margin ≥ this
_BISECT_TOL_S = 1e-6
ERROR_INPUTS = ("vy", "r", "fyf", "steer")  # what :meth:`RealLoop.error_gains` bounds the effect of


@dataclass(frozen=True)
class RealLoop:
    """The parameters of the loop that runs (SI units). ``inner`` is the controller file's inner-loop object."""

    m: float
    iz: float
    lf: float
    lr: float
    vx: float
    cf: float  # front axle cornering stiffness, N/rad
    cr0: float
    cr_uncertainty: float
    steer_lag: float  # actuator time constant, s (0: the wheel follows the command at once)
    period_s: float  # controller task period = sampling period
    K: tuple[float, float, float]  # Fyf = K·[vy, r − r_ref, ∫(r − r_ref)]
    inner: dict[str, Any]

    @classmethod
    def from_file(cls, vehicle: dict[str, Any], inner: dict[str, Any], K: Any,
                  period_s: float | None = None) -> RealLoop:
        """From a controller file's ``vehicle`` and ``inner`` objects (period: the inner loop's, else 10 ms)."""
        try:
            names = ("m", "iz", "lf", "lr", "vx", "cf", "cr0", "cr_uncertainty", "steer_lag")
            values = {k: float(vehicle[k]) for k in names}
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"vehicle parameters lack a number for the real-loop model: {exc}") from None
        period = period_s if period_s is not None else float(inner.get("period_s") or 0.01)
        return cls(**values, period_s=period, K=tuple(float(k) for k in K), inner=dict(inner))

    # -- the pieces ---------------------------------------------------------------------------------------
    def plant(self, lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C): state [vy, r, δ], input δ_cmd, outputs [vy, r, Fyf]. Without an actuator lag the wheel
        is given a 10 µs one (far below any period), which keeps the same state and changes no margin."""
        cr = self.cr0 * (1.0 + lam * self.cr_uncertainty)
        m, iz, lf, lr, vx, cf = self.m, self.iz, self.lf, self.lr, self.vx, self.cf
        # Fyf = cf·δ − cf/vx·vy − cf·lf/vx·r ;  Fyr = −cr/vx·vy + cr·lr/vx·r
        f_front = np.array([-cf / vx, -cf * lf / vx, cf])
        f_rear = np.array([-cr / vx, cr * lr / vx, 0.0])
        A = np.zeros((3, 3))
        A[0] = (f_front + f_rear) / m
        A[0, 1] -= vx
        A[1] = (lf * f_front - lr * f_rear) / iz
        C = np.vstack([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], f_front])
        lag = max(self.steer_lag, 1e-5)
        A[2, 2] = -1.0 / lag
        B = np.array([[0.0], [0.0], [1.0 / lag]])
        return A, B, C

    def controller(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Ac, Bc, Cc, Dc) of c_k = Ac·c_{k−1} + Bc·y_k, δ_cmd,k = Cc·c_{k−1} + Dc·y_k; y = [vy, r, Fyf]."""
        T = self.period_s
        k_vy, k_r, k_i = self.K
        # the law: I_k = I_{k−1} + T·r_k, u_k = k_vy·vy + k_r·r + k_i·I_k
        u_c = np.array([k_i])  # u_k = u_c·I_{k−1} + u_y·y_k
        u_y = np.array([k_vy, k_r + k_i * T, 0.0])
        kind = self.inner.get("kind")
        if kind == "pi":
            p1, p2 = float(self.inner["p1"]), float(self.inner["p2"])
            ff = 1.0 / self.cf if self.inner.get("feedforward") else 0.0
            # e_k = u_k − Fyf_k, J_k = J_{k−1} + T·e_k, δ = ff·u_k + p1·e_k + p2·J_k
            e_c = np.array([k_i, 0.0])  # e_k = e_c·[I, J]_{k−1} + e_y·y_k
            e_y = u_y - np.array([0.0, 0.0, 1.0])
            Ac = np.array([[1.0, 0.0], e_c * T + np.array([0.0, 1.0])])
            Bc = np.vstack([[0.0, T, 0.0], T * e_y])
            Cc = (p1 + p2 * T) * e_c + np.array([0.0, p2]) + ff * np.array([k_i, 0.0])
            Dc = (p1 + p2 * T) * e_y + ff * u_y
            return Ac, Bc, Cc[None, :], Dc[None, :]
        if kind == "inversion":
            geometry = np.array([1.0, self.lf, 0.0]) / self.vx
            return (np.array([[1.0]]), np.array([[0.0, T, 0.0]]), (u_c / self.cf)[None, :],
                    (u_y / self.cf + geometry)[None, :])
        raise InputError(f"unknown inner-loop kind {kind!r}")

    # -- the closed loop ----------------------------------------------------------------------------------
    def transition(self, lam: float, tau: float) -> np.ndarray:
        """The closed loop's matrix from t_k to t_{k+1} at loop delay ``tau`` (state: plant, controller,
        the d + 1 commands still in flight)."""
        return self.closed_loop(lam, tau)[0]

    def closed_loop(self, lam: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """(M, E): :meth:`transition`'s M and how errors enter it, z_{k+1} = M·z_k + E·w_k, with w_k the
        :data:`ERROR_INPUTS`: errors on the vy, r and Fyf the controller reads at t_k (an error on the reference
        r_d counts as one on r, negated) and on the command it sends (δ_cmd as the wire carries it)."""
        if not tau >= 0:
            raise InputError(f"loop delay must be non-negative, got {tau!r}")
        A, B, Cy = self.plant(lam)
        Ac, Bc, Cc, Dc = self.controller()
        T = self.period_s
        d = int(math.floor(tau / T + 1e-12))
        f = tau - d * T
        n, nc = A.shape[0], Ac.shape[0]
        hold = _exact_hold(A, B)
        Phi_f, G_f = hold(f)
        Phi_r, G_r = hold(T - f)
        Phi = Phi_r @ Phi_f
        G_old = Phi_r @ G_f  # the command in effect over [t_k, t_k + f)
        G_new = G_r  # the command that takes effect at t_k + f
        q = d + 1  # queue [v_{k−1}, …, v_{k−d−1}]
        N = n + nc + q
        M = np.zeros((N, N))
        old = slice(n + nc + q - 1, n + nc + q)
        Y = np.zeros((3, N))  # the measurement y_k = Cy·x_k
        Y[:, :n] = Cy
        V = Dc @ Y  # the command computed at t_k, v_k
        V[:, n:n + nc] += Cc
        M[:n] = Phi @ np.eye(n, N)
        M[:n, old] += G_old
        new = V if d == 0 else np.eye(N)[n + nc + d - 1:n + nc + d]
        M[:n] += G_new @ new
        M[n:n + nc] = Bc @ Y
        M[n:n + nc, n:n + nc] += Ac
        M[n + nc] = V[0]
        for i in range(1, q):
            M[n + nc + i, n + nc + i - 1] = 1.0
        sent = np.hstack([Dc, np.ones((1, 1))])  # what the errors do to the command v_k on the wire
        E = np.zeros((N, len(ERROR_INPUTS)))
        E[n:n + nc, :3] = Bc
        E[n + nc] = sent[0]
        if d == 0:  # the command computed now takes effect within this period
            E[:n] = G_new @ sent
        return M, E

    def spectral_radius(self, lam: float, tau: float) -> tuple[float, complex]:
        eig = np.linalg.eigvals(self.transition(lam, tau))
        z = eig[np.argmax(np.abs(eig))]
        return float(abs(z)), complex(z)

    def margin(self, lam: float) -> dict[str, Any]:
        """Loop-delay margin at ``lam``: scan for the first unstable τ, bisect it, read the critical frequency."""
        rho0, _ = self.spectral_radius(lam, 0.0)
        if rho0 >= 1.0:
            return {"lambda": lam, "loop_delay_margin_s": 0.0, "crossover_hz": None,
                    "spectral_radius_at_0": rho0}
        lo = 0.0
        hi = None
        for tau in np.arange(SCAN_STEP_S, SCAN_LIMIT_S + SCAN_STEP_S / 2, SCAN_STEP_S):
            if self.spectral_radius(lam, float(tau))[0] >= 1.0:
                hi = float(tau)
                break
            lo = float(tau)
        if hi is None:
            return {"lambda": lam, "loop_delay_margin_s": math.inf, "crossover_hz": None,
                    "spectral_radius_at_0": rho0}
        while hi - lo > _BISECT_TOL_S:
            mid = 0.5 * (lo + hi)
            if self.spectral_radius(lam, mid)[0] >= 1.0:
                hi = mid
            else:
                lo = mid
        _, z = self.spectral_radius(lam, hi)
        return {"lambda": lam, "loop_delay_margin_s": hi,
                "crossover_hz": abs(math.atan2(z.imag, z.real)) / (2 * math.pi * self.period_s),
                "spectral_radius_at_0": rho0}

    def error_gains(self, lam: float, tau: float, *, late_s: float = 0.0, horizon_s: float = 30.0,
                    substeps: int = 10) -> dict[str, float]:
        """The peak-to-peak gain from each error to the yaw rate: for errors bounded by |w_i,k| ≤ ε_i,
        |Δr(t)| ≤ Σ_i gain_i·ε_i at every instant t (the ℓ1 norm of each impulse response, taken at ``substeps``
        instants of every period, the largest of them, over ``horizon_s`` of a stable loop).

        The errors are the :data:`ERROR_INPUTS` (see :meth:`closed_loop`) and ``"late"``: a command taking effect
        up to ``late_s`` later than ``tau`` (a frame a few stuff bits longer), per unit of its change from the
        command before. Linear: it bounds the loop where it is linear (tyres below saturation, the demand below
        u_max)."""
        M, E = self.closed_loop(lam, tau)
        A, B, _ = self.plant(lam)
        T = self.period_s
        d = int(math.floor(tau / T + 1e-12))
        f = tau - d * T
        if not 0 <= late_s < T - f:
            raise InputError(f"late_s must be from 0 to the rest of the period ({T - f:g} s), got {late_s!r}")
        n, nc = A.shape[0], self.controller()[0].shape[0]
        N = M.shape[0]
        hold = _exact_hold(A, B)
        old = np.eye(N)[N - 1]  # the command in effect until t_k + f
        new = M[n + nc] if d == 0 else np.eye(N)[n + nc + d - 1]  # the one from then on (v_k when d = 0)
        x_of = np.eye(n, N)

        def r_at(h: float) -> tuple[np.ndarray, np.ndarray, float]:
            """r(t_k + h) = row·z_k + direct·w_k + late·(change of the command), within the period."""
            if h <= f:
                Phi_h, G_h = hold(h)
                return Phi_h[1] @ x_of + G_h[1, 0] * old, np.zeros(E.shape[1]), 0.0
            Phi_f, G_f = hold(f)
            Phi_g, G_g = hold(h - f)
            row = (Phi_g @ Phi_f)[1] @ x_of + (Phi_g @ G_f)[1, 0] * old + G_g[1, 0] * new
            direct = G_g[1, 0] * E[n + nc] if d == 0 else np.zeros(E.shape[1])
            late_part = hold(min(h - f, late_s))[1]
            return row, direct, -float((hold(h - f - min(h - f, late_s))[0] @ late_part)[1, 0])

        rows, direct, late_direct = zip(*(r_at(h) for h in np.arange(substeps) * T / substeps))
        R, D = np.array(rows), np.array(direct)
        Phi_rest, _ = hold(T - f - late_s)
        late_col = np.zeros(N)  # the late command's effect on z_{k+1}: v_old instead of v_new for late_s
        late_col[:n] = -(Phi_rest @ hold(late_s)[1])[:, 0]
        inputs = np.column_stack([E, late_col])
        total = np.abs(np.column_stack([D, np.array(late_direct)]))  # k = 0
        z = inputs.copy()
        for _ in range(int(round(horizon_s / T))):
            total += np.abs(R @ z)
            z = M @ z
        return {name: float(total[:, i].max()) for i, name in enumerate((*ERROR_INPUTS, "late"))}


def saturated_ringing(loop: RealLoop, lam: float, tau: float) -> dict[str, Any] | None:
    """Describing-function estimate of the ±u_max limit cycle of an unstable loop at loop delay ``tau``.

    The saturation on the force demand acts like a gain g < 1 on the outer law (its describing function has no
    phase), so the loop settles where g·K is marginally stable at ``tau``: bisection on g, the frequency of the
    critical eigenvalue there is the predicted ringing. None when the loop is stable at ``tau`` (no cycle)."""
    def radius(g: float) -> tuple[float, complex]:
        scaled = dataclasses.replace(loop, K=tuple(g * k for k in loop.K))
        return scaled.spectral_radius(lam, tau)

    if radius(1.0)[0] < 1.0:
        return None
    lo, hi = 0.0, 1.0
    while hi - lo > 1e-6:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid)[0] < 1.0 else (lo, mid)
    z = radius(hi)[1]
    return {"loop_delay_s": tau, "gain_factor": hi,
            "frequency_hz": abs(math.atan2(z.imag, z.real)) / (2 * math.pi * loop.period_s)}


def _exact_hold(A: np.ndarray, B: np.ndarray) -> Any:
    """h ↦ (e^{Ah}, ∫₀ʰ e^{As}ds·B) by A's eigen-decomposition (A is 3×3 with distinct eigenvalues here; scipy's
    expm is exact too but costs a hundred times more, and the margin search needs thousands of these)."""
    lam, V = np.linalg.eig(A)
    Vi = np.linalg.inv(V)
    VB = Vi @ B

    def hold(h: float) -> tuple[np.ndarray, np.ndarray]:
        e = np.exp(lam * h)
        phi = np.where(np.abs(lam * h) > 1e-9, (e - 1.0) / np.where(lam == 0, 1.0, lam), h)
        return (V @ (e[:, None] * Vi)).real, (V @ (phi[:, None] * VB)).real

    return hold


def verify_real_loop(loop: RealLoop, *, n_lambda: int = N_LAMBDA) -> dict[str, Any]:
    """Margins of the loop that runs over the λ grid, the worst of them, and the linear sampled-data
    simulation at that margin (its ringing frequency must be the crossover)."""
    rows = [loop.margin(float(lam)) for lam in np.linspace(-1.0, 1.0, n_lambda)]
    worst = min(rows, key=lambda r: r["loop_delay_margin_s"])
    tau = worst["loop_delay_margin_s"]
    half = loop.period_s / 2
    out: dict[str, Any] = {
        "model": "linear plant (front and rear stiffness), actuator lag, controller and inner loop in discrete "
                 "time at the period, measurements sampled together, command after the loop delay, then held",
        "period_s": loop.period_s,
        "inner": loop.inner.get("kind"),
        "loop_delay_margin_s": tau,
        "delay_margin_s": tau + half,  # effective: the loop delay plus the hold's mean delay
        "crossover_hz": worst["crossover_hz"],
        "worst_lambda": worst["lambda"],
        "per_lambda": rows,
    }
    if math.isfinite(tau) and tau > 0:
        out["simulated_at_margin"] = simulate_linear(loop, worst["lambda"], tau)
    return out


def simulate_linear(loop: RealLoop, lam: float, tau: float, periods: int = 1000) -> dict[str, Any]:
    """Sampled-data simulation of the linear loop at loop delay ``tau`` from a yaw-rate kick: the ringing
    frequency (sign changes of Δr over the last half: a slow integral mode cannot hide them) and the growth of
    Δr's envelope per second."""
    M = loop.transition(lam, tau)
    x = np.zeros(M.shape[0])
    x[1] = 1e-3
    r = np.empty(periods)
    for k in range(periods):
        r[k] = x[1]
        x = M @ x
    tail = np.diff(r)[periods // 2:]
    signs = np.signbit(tail)
    crossings = np.count_nonzero(signs[1:] != signs[:-1])
    seconds = tail.size * loop.period_s
    half = tail.size // 2
    a, b = np.max(np.abs(tail[:half])), np.max(np.abs(tail[half:]))
    growth = math.log(b / a) / (half * loop.period_s) if a > 0 and b > 0 else None
    return {"loop_delay_s": tau, "frequency_hz": crossings / 2.0 / seconds, "growth_per_s": growth}
