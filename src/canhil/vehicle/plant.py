"""The nonlinear single-track plant: the truth the HIL side simulates.

State: lateral velocity vy, yaw rate r, road-wheel angle δ (the steering actuator), and yaw angle ψ and
position X, Y (earth frame) for plotting the path. The longitudinal speed vx is imposed (a speed controller is
assumed to hold it), so longitudinal dynamics are not modelled; :meth:`Plant.set_vx` changes it between steps.

    α_f = δ − atan((vy + lf·r)/vx),   α_r = −atan((vy − lr·r)/vx)      (exact slip angles)
    m·(v̇y + vx·r) = Fyf·cos δ + Fyr,  Iz·ṙ = lf·Fyf·cos δ − lr·Fyr

Fyf, Fyr are axle forces from :mod:`canhil.vehicle.tyre` at the static axle loads. The actuator follows
its command with a first-order lag whose rate is limited (dδ/dt = clip((δ_cmd − δ)/T, ±rate)), and δ_cmd is
clipped to ±steer_max. The actuator does not depend on the vehicle state, so it is integrated exactly
(piecewise linear, then exponential) and RK4 sees the exact δ at its stages: the rate-limit corner is not
smeared over a step.

The RK4 is written on plain floats: for five states a numpy array costs more in overhead than it saves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from canhil.errors import InputError
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.tyre import make_tyre

MIN_VX = 1.0  # m/s; the slip angles and the RK4 step become stiff towards standstill

# A remaining interval shorter than this (s) is absorbed into the previous step instead of taken on its own.
_TIME_EPS = 1e-12


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    """A snapshot of the plant: sensor values (r, vy, ay) and the internal truth (forces, slips, path)."""

    t: float  # s
    vx: float  # m/s
    vy: float  # m/s
    r: float  # yaw rate, rad/s
    ay: float  # lateral acceleration v̇y + vx·r (what an accelerometer at the CG reads), m/s²
    fyf: float  # front axle lateral force in the tyre frame, N
    fyr: float  # rear axle lateral force, N
    delta: float  # actual road-wheel angle, rad
    delta_cmd: float  # road-wheel angle demanded (before the ±steer_max clip), rad
    alpha_f: float  # front slip angle, rad
    alpha_r: float  # rear slip angle, rad
    psi: float  # yaw angle, rad
    x: float  # earth-frame position, m
    y: float  # m


def _finite(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _check_vx(vx: float) -> float:
    vx = _finite("vx", vx)
    if vx < MIN_VX:
        raise InputError(f"vx must be at least {MIN_VX} m/s (the single-track model is singular at "
                         f"standstill), got {vx!r}")
    return vx


def actuator_step(delta: float, target: float, h: float, lag: float, rate: float) -> float:
    """Road-wheel angle after ``h`` seconds of δ̇ = clip((target − δ)/lag, ±rate), solved exactly."""
    error = target - delta
    band = rate * lag  # below this error the lag is not rate limited
    if abs(error) > band:
        ramp_time = (abs(error) - band) / rate
        if h <= ramp_time:
            return delta + math.copysign(rate * h, error)
        h -= ramp_time
        error = math.copysign(band, error)
    if lag == 0.0:
        return target
    return target - error * math.exp(-h / lag)


class Plant:
    """Single-track vehicle with saturating tyres and a steering actuator, integrated by fixed-step RK4."""

    def __init__(self, params: VehicleParams, *, vx: float | None = None) -> None:
        self.params = params
        self._front = make_tyre(params.tyre_model, params.cf, params.mu, params.fzf)
        self._rear = make_tyre(params.tyre_model, params.cr0, params.mu, params.fzr)
        self._vx = _check_vx(params.vx if vx is None else vx)
        self.t = 0.0
        self._vy = self._r = self._psi = self._x = self._y = 0.0
        self._delta = 0.0
        self._delta_cmd = 0.0
        self._target = 0.0

    @property
    def vx(self) -> float:
        return self._vx

    def set_steer_command(self, delta_cmd: float) -> None:
        """Road-wheel angle demand (rad), held until changed; the actuator clips it to ±steer_max."""
        self._delta_cmd = _finite("steer command", delta_cmd)
        limit = self.params.steer_max
        self._target = min(limit, max(-limit, self._delta_cmd))

    def set_vx(self, vx: float) -> None:
        """Change the imposed longitudinal speed (m/s) from now on."""
        self._vx = _check_vx(vx)

    def advance_to(self, t: float) -> None:
        """Integrate to ``t`` (s) in RK4 steps of ``params.dt``, the last one shortened to end at ``t``."""
        t = _finite("time", t)
        if t < self.t:
            raise InputError(f"cannot advance the plant backwards: now {self.t!r} s, asked for {t!r} s")
        dt = self.params.dt
        while t - self.t > dt + _TIME_EPS:
            self._step(dt)
            self.t += dt
        h = t - self.t
        if h > _TIME_EPS:
            self._step(h)
        self.t = t

    def _forces(self, vy: float, r: float, delta: float) -> tuple[float, float, float, float]:
        """(Fyf, Fyr, α_f, α_r) at the given state and road-wheel angle."""
        p = self.params
        alpha_f = delta - math.atan((vy + p.lf * r) / self._vx)
        alpha_r = -math.atan((vy - p.lr * r) / self._vx)
        return self._front.force(alpha_f), self._rear.force(alpha_r), alpha_f, alpha_r

    def _step(self, h: float) -> None:
        p = self.params
        vx, m, iz, lf, lr = self._vx, p.m, p.iz, p.lf, p.lr
        front, rear = self._front.force, self._rear.force
        atan, cos, sin = math.atan, math.cos, math.sin
        delta0 = self._delta
        delta_half = actuator_step(delta0, self._target, 0.5 * h, p.steer_lag, p.steer_rate_max)
        delta1 = actuator_step(delta0, self._target, h, p.steer_lag, p.steer_rate_max)
        cos_half = cos(delta_half)

        def deriv(vy: float, r: float, psi: float, delta: float, cos_delta: float) -> tuple[float, ...]:
            fyf = front(delta - atan((vy + lf * r) / vx)) * cos_delta
            fyr = rear(-atan((vy - lr * r) / vx))
            c, s = cos(psi), sin(psi)
            return ((fyf + fyr) / m - vx * r, (lf * fyf - lr * fyr) / iz, r, vx * c - vy * s, vx * s + vy * c)

        vy, r, psi, x, y = self._vy, self._r, self._psi, self._x, self._y
        k1 = deriv(vy, r, psi, delta0, cos(delta0))
        g = 0.5 * h
        k2 = deriv(vy + g * k1[0], r + g * k1[1], psi + g * k1[2], delta_half, cos_half)
        k3 = deriv(vy + g * k2[0], r + g * k2[1], psi + g * k2[2], delta_half, cos_half)
        k4 = deriv(vy + h * k3[0], r + h * k3[1], psi + h * k3[2], delta1, cos(delta1))
        w = h / 6.0
        self._vy = vy + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        self._r = r + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        self._psi = psi + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
        self._x = x + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
        self._y = y + w * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
        self._delta = delta1

    def outputs(self) -> PlantOutputs:
        vy, r, delta = self._vy, self._r, self._delta
        fyf_tyre, fyr, alpha_f, alpha_r = self._forces(vy, r, delta)
        ay = (fyf_tyre * math.cos(delta) + fyr) / self.params.m
        return PlantOutputs(t=self.t, vx=self._vx, vy=vy, r=r, ay=ay, fyf=fyf_tyre, fyr=fyr, delta=delta,
                            delta_cmd=self._delta_cmd, alpha_f=alpha_f, alpha_r=alpha_r, psi=self._psi,
                            x=self._x, y=self._y)
