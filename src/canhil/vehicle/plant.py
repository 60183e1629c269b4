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
        self._outputs: PlantOutputs | None = None

    @property
    def vx(self) -> float:
        return self._vx

    @property
    def delta_cmd(self) -> float:
        """The road-wheel angle demand last set (before the ±steer_max clip), rad."""
        return self._delta_cmd

    def set_steer_command(self, delta_cmd: float) -> None:
        """Road-wheel angle demand (rad), held until changed; the actuator clips it to ±steer_max."""
        self._delta_cmd = _finite("steer command", delta_cmd)
        limit = self.params.steer_max
        self._target = min(limit, max(-limit, self._delta_cmd))
        self._outputs = None

    def set_motion(self, vy: float, r: float, delta: float) -> None:
        """Put the plant in this lateral motion (m/s, rad/s, road-wheel rad), e.g. to linearise it around it."""
        self._vy, self._r, self._delta = _finite("vy", vy), _finite("r", r), _finite("delta", delta)
        self._outputs = None

    def set_vx(self, vx: float) -> None:
        """Change the imposed longitudinal speed (m/s) from now on."""
        self._vx = _check_vx(vx)
        self._outputs = None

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
        if t != self.t:
            self.t = t
            self._outputs = None

    def _step(self, h: float) -> None:
        p = self.params
        vx = self._vx
        inv_vx = 1.0 / vx
        lf, lr, inv_m, lf_iz, lr_iz = p.lf, p.lr, 1.0 / p.m, p.lf / p.iz, p.lr / p.iz
        front, rear = self._front.force, self._rear.force
        atan, cos, sin = math.atan, math.cos, math.sin

        def accel(vy: float, r: float, delta: float, cos_delta: float) -> tuple[float, float]:
            """(v̇y, ṙ) of the single-track equations."""
            fyf = front(delta - atan((vy + lf * r) * inv_vx)) * cos_delta
            fyr = rear(atan((lr * r - vy) * inv_vx))
            return (fyf + fyr) * inv_m - vx * r, lf_iz * fyf - lr_iz * fyr

        d0 = self._delta
        dh = actuator_step(d0, self._target, 0.5 * h, p.steer_lag, p.steer_rate_max)
        d1 = actuator_step(d0, self._target, h, p.steer_lag, p.steer_rate_max)
        cos_dh = cos(dh)
        g = 0.5 * h
        vy1, r1, psi1 = self._vy, self._r, self._psi
        a1, b1 = accel(vy1, r1, d0, cos(d0))
        vy2, r2, psi2 = vy1 + g * a1, r1 + g * b1, psi1 + g * r1
        a2, b2 = accel(vy2, r2, dh, cos_dh)
        vy3, r3, psi3 = vy1 + g * a2, r1 + g * b2, psi1 + g * r2
        a3, b3 = accel(vy3, r3, dh, cos_dh)
        vy4, r4, psi4 = vy1 + h * a3, r1 + h * b3, psi1 + h * r3
        a4, b4 = accel(vy4, r4, d1, cos(d1))
        w = h / 6.0
        self._vy = vy1 + w * (a1 + 2.0 * (a2 + a3) + a4)
        self._r = r1 + w * (b1 + 2.0 * (b2 + b3) + b4)
        self._psi = psi1 + w * (r1 + 2.0 * (r2 + r3) + r4)
        self._delta = d1
        # the path, Ẋ = vx·cos ψ − vy·sin ψ and Ẏ = vx·sin ψ + vy·cos ψ, at the same four stages
        c1, c2, c3, c4 = cos(psi1), cos(psi2), cos(psi3), cos(psi4)
        s1, s2, s3, s4 = sin(psi1), sin(psi2), sin(psi3), sin(psi4)
        self._x += w * (vx * (c1 + 2.0 * (c2 + c3) + c4) - vy1 * s1 - 2.0 * (vy2 * s2 + vy3 * s3) - vy4 * s4)
        self._y += w * (vx * (s1 + 2.0 * (s2 + s3) + s4) + vy1 * c1 + 2.0 * (vy2 * c2 + vy3 * c3) + vy4 * c4)
        self._outputs = None

    def outputs(self) -> PlantOutputs:
        """The current snapshot (cached until the state, the command or the speed changes)."""
        if self._outputs is None:
            p = self.params
            vy, r, delta, vx = self._vy, self._r, self._delta, self._vx
            alpha_f = delta - math.atan((vy + p.lf * r) / vx)
            alpha_r = math.atan((p.lr * r - vy) / vx)
            fyf, fyr = self._front.force(alpha_f), self._rear.force(alpha_r)
            ay = (fyf * math.cos(delta) + fyr) / p.m
            self._outputs = PlantOutputs(self.t, vx, vy, r, ay, fyf, fyr, delta, self._delta_cmd,
                                         alpha_f, alpha_r, self._psi, self._x, self._y)
        return self._outputs
