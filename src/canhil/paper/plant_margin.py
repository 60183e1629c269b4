"""The real-loop margin on the plant that runs, by numerical linearisation of the loop's code.

:mod:`canhil.control.realloop` computes the margin of the loop the ECUs run on the single-track model, linear
and analytical. On a plant that model does not describe (the multi-body plant), the same loop is linearised
numerically instead: the running objects — the plant with its actuator, :class:`canhil.control.law.PiLaw`,
the inner loop of the controller file — are perturbed about the operating point (straight running at the
scenario's speed, settled) over one controller period, with the measurements sampled at the period's start and
the command computed from them taking effect a loop delay τ later and then held (what the vehicle ECU does), and
the Jacobian of that one-period map is taken by central differences. The loop is stable at τ iff the map's
spectral radius is below 1; the **loop-delay margin** is the smallest τ where it reaches 1 (scanned, then
bisected), and the critical eigenvalue's angle gives the crossover frequency. The position and heading states
(X, Y, ψ) feed nothing back and are left out (their eigenvalue is exactly 1).

Run on the single-track plant at the nominal rear stiffness, the same code gives the analytical model's margin
at λ = 0 (a test checks it), so the two plants' margins are measured the same way: their difference is the
margin the model mismatch eats.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from canhil.control.inner import make_inner_loop
from canhil.control.law import ControllerFile, PiLaw
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.multibody import MultiBodyPlant
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import Plant
from canhil.vehicle.plants import PlantSpec, make_plant
from canhil.vehicle.tyre import make_tyre

SETTLE_S = 20.0  # straight running before the operating point is taken (the cruise controller's ~2 s, ten times)
SCAN_STEP_S = 2.5e-3
SCAN_LIMIT_S = 0.3
BISECT_TOL_S = 1e-5
_MB_FIXED = (0, 1, 4)  # X, Y, ψ: no dynamics depend on them
_CONTROLLER_STEPS = (1e-6, 1e-5)  # the law's and the inner loop's integrals
_COMMAND_STEP = 1e-6  # rad


class _PlantState:
    """A plant's state as a vector, and a fresh plant at any state (at time 0)."""

    def __init__(self, spec: PlantSpec, params: VehicleParams) -> None:
        straight = Manoeuvre("straight", "straight running", SETTLE_S, params.vx, params.mu, ())
        self.plant = make_plant(spec, params, straight)
        if isinstance(self.plant, MultiBodyPlant):
            self.plant.advance_to(SETTLE_S)
            self.full = np.array(self.plant.state)
            self.index = [i for i in range(self.full.size) if i not in _MB_FIXED]
        else:
            self.full = np.zeros(3)  # [vy, r, δ] of the single-track plant, straight running
            self.index = [0, 1, 2]
        self.x0 = self.full[self.index]
        self.steps = np.maximum(1e-6, 1e-6 * np.abs(self.x0))

    def at(self, x: np.ndarray) -> Plant | MultiBodyPlant:
        if isinstance(self.plant, MultiBodyPlant):
            full = self.full.copy()
            full[self.index] = x
            return self.plant.copy_at(tuple(float(v) for v in full))
        plant = Plant(self.plant.params)
        plant.set_motion(float(x[0]), float(x[1]), float(x[2]))
        return plant

    def read(self, plant: Plant | MultiBodyPlant) -> np.ndarray:
        if isinstance(plant, MultiBodyPlant):
            return np.array(plant.state)[self.index]
        o = plant.outputs()
        return np.array([o.vy, o.r, o.delta])


class NumericLoop:
    """The one-period map z_k → z_{k+1} of the running code, z = [plant, I, J, v_{k−1} … v_{k−d−1}]."""

    def __init__(self, cf: ControllerFile, plant: _PlantState, tau: float) -> None:
        self.cf, self.plant = cf, plant
        self.T = float(cf.inner.get("period_s", 0.01))
        self.d = int(math.floor(tau / self.T + 1e-12))
        self.f = tau - self.d * self.T
        design = VehicleParams.from_dict(cf.vehicle)
        self._design = design
        self._slip = make_tyre(design.tyre_model, design.cf, design.mu, design.fzf).slip
        self.n_plant = plant.x0.size
        self.n = self.n_plant + 2 + self.d + 1

    def step(self, z: np.ndarray) -> np.ndarray:
        n, cf = self.n_plant, self.cf
        plant = self.plant.at(z[:n])
        queue = [float(v) for v in z[n + 2:]]  # [v_{k−1}, …, v_{k−d−1}]
        plant.set_steer_command(queue[-1])
        out = plant.outputs()
        law = PiLaw(cf)
        law.integral = float(z[n])
        inner = make_inner_loop(cf.inner, cf_front=self._design.cf, lf=self._design.lf, slip_for_force=self._slip)
        if hasattr(inner, "integral"):  # the PI force loop; the tyre inversion has no state
            inner.integral = float(z[n + 1])
        step = law.update(out.r, 0.0, out.vy if cf.needs_vy else None, self.T)
        v = inner.update(step.fyf_demand, out.fyf, out.r, out.vy, out.vx, self.T)
        plant.advance_to(self.f)
        plant.set_steer_command(v if self.d == 0 else queue[self.d - 1])
        plant.advance_to(self.T)
        return np.concatenate([self.plant.read(plant), [law.integral, getattr(inner, "integral", 0.0), v],
                               queue[:-1]])

    def jacobian(self) -> np.ndarray:
        z0 = np.concatenate([self.plant.x0, np.zeros(2 + self.d + 1)])
        h = np.concatenate([self.plant.steps, _CONTROLLER_STEPS, [_COMMAND_STEP] * (self.d + 1)])
        cols = []
        for i in range(self.n):
            e = np.zeros(self.n)
            e[i] = h[i]
            cols.append((self.step(z0 + e) - self.step(z0 - e)) / (2 * h[i]))
        return np.array(cols).T


def _radius(cf: ControllerFile, plant: _PlantState, tau: float) -> tuple[float, complex]:
    eig = np.linalg.eigvals(NumericLoop(cf, plant, tau).jacobian())
    z = eig[np.argmax(np.abs(eig))]
    return float(abs(z)), complex(z)


def numeric_margin(cf: ControllerFile, spec: PlantSpec, params: VehicleParams) -> dict[str, Any]:
    """The loop-delay margin of ``cf``'s loop on plant ``spec`` (``params``: the run's vehicle, its μ and vx)."""
    plant = _PlantState(spec, params)
    T = float(cf.inner.get("period_s", 0.01))
    out: dict[str, Any] = {"plant": spec.text, "operating_point": {"vx_m_s": float(plant.plant.vx)},
                           "period_s": T}
    rho0, _ = _radius(cf, plant, 0.0)
    out["spectral_radius_at_0"] = rho0
    if rho0 >= 1.0:
        return {**out, "loop_delay_margin_s": 0.0, "crossover_hz": None}
    lo, hi = 0.0, None
    for tau in np.arange(SCAN_STEP_S, SCAN_LIMIT_S + SCAN_STEP_S / 2, SCAN_STEP_S):
        if _radius(cf, plant, float(tau))[0] >= 1.0:
            hi = float(tau)
            break
        lo = float(tau)
    if hi is None:
        return {**out, "loop_delay_margin_s": math.inf, "crossover_hz": None}
    while hi - lo > BISECT_TOL_S:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _radius(cf, plant, mid)[0] >= 1.0 else (mid, hi)
    z = _radius(cf, plant, hi)[1]
    return {**out, "loop_delay_margin_s": hi, "crossover_hz": abs(math.atan2(z.imag, z.real)) / (2 * math.pi * T)}
