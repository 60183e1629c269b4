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

The RK4 step, the actuator and the tyre forces are in C (``canhil._core.SingleTrack``): the vehicle ECU takes a
step every emulated millisecond and at every bus event in between, and in Python they were a fifth of a
virtual-time run. This class validates and keeps the Python interface; the state lives in the compiled object.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from canhil._core import SingleTrack, TrackingStats, actuator_step
from canhil.errors import InputError
from canhil.vehicle.manoeuvres import reference_denominator
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.tyre import make_tyre

__all__ = ["MIN_VX", "CompiledPlant", "Plant", "PlantOutputs", "TrackingStats", "actuator_step"]

MIN_VX = 1.0  # m/s; the slip angles and the RK4 step become stiff towards standstill

# A remaining interval shorter than this (s) is absorbed into the previous step instead of taken on its own.
_TIME_EPS = 1e-12


class PlantOutputs(NamedTuple):
    """A snapshot of the plant: sensor values (r, vy, ay) and the internal truth (forces, slips, path).

    A named tuple, not a frozen dataclass: the vehicle ECU takes one after every plant step, and a frozen
    dataclass of 14 fields took ten times as long to build."""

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


def finite(name: str, value: float) -> float:
    """``value`` as a float, refused (naming ``name``) unless it is a finite number."""
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _check_vx(vx: float) -> float:
    vx = finite("vx", vx)
    if vx < MIN_VX:
        raise InputError(f"vx must be at least {MIN_VX} m/s (the single-track model is singular at "
                         f"standstill), got {vx!r}")
    return vx


class CompiledPlant:
    """What the plants in the compiled core share: time, the steering command with its clip, stepping to an
    instant in steps of ``_step`` (the last one shortened), the outputs' snapshot cached until something changes.
    A subclass sets ``params``, ``_core``, ``_limit`` (the angle clip) and ``_step`` (the RK4 step)."""

    _core: Any
    _limit: float
    _step: float
    _delta_cmd: float
    _outputs: PlantOutputs | None
    variables: dict[str, dict[str, str]] = {}  # no FMU's variables to name

    @property
    def vx(self) -> float:
        return self._core.vx

    @property
    def t(self) -> float:
        """Time the plant has been integrated to, s."""
        return self._core.t

    @property
    def delta_cmd(self) -> float:
        """The road-wheel angle demand last set (before the clip), rad."""
        return self._delta_cmd

    def set_steer_command(self, delta_cmd: float) -> None:
        """Road-wheel angle demand (rad), held until changed; the actuator clips it to ±its angle limit."""
        if type(delta_cmd) is not float or not math.isfinite(delta_cmd):  # as in advance_to
            delta_cmd = finite("steer command", delta_cmd)
        self._delta_cmd = delta_cmd
        limit = self._limit
        self._core.target = min(limit, max(-limit, self._delta_cmd))
        self._outputs = None

    def advance_to(self, t: float) -> None:
        """Integrate to ``t`` (s) in RK4 steps of ``_step``, the last one shortened to end at ``t``."""
        if self._core.advance(self._forward(t), self._step, _TIME_EPS):
            self._outputs = None

    def advance_and_sample(self, t: float, r_ref: float, stats: TrackingStats) -> None:
        """:meth:`advance_to` ``t``, then add the outputs there to ``stats`` against the yaw-rate reference
        ``r_ref``: the vehicle ECU's 1 ms step, in one compiled call (as separate calls they were a fifth of a
        virtual-time run)."""
        if self._core.advance_sample(self._forward(t), self._step, _TIME_EPS, r_ref, stats):
            self._outputs = None

    def _forward(self, t: float) -> float:
        """``t`` as a float, refused if it is not finite or before the plant's time."""
        if type(t) is not float or not math.isfinite(t):  # finite's check, its call saved on the common case
            t = finite("time", t)
        if t < self._core.t:
            raise InputError(f"cannot advance the plant backwards: now {self._core.t!r} s, asked for {t!r} s")
        return t

    def outputs(self) -> PlantOutputs:
        """The current snapshot (cached until the state, the command or the speed changes)."""
        if self._outputs is None:
            self._outputs = PlantOutputs(*self._core.snapshot(self._delta_cmd))
        return self._outputs

    def close(self) -> None:
        """Nothing to free: the state lives in the compiled object."""


class Plant(CompiledPlant):
    """Single-track vehicle with saturating tyres and a steering actuator, integrated by fixed-step RK4."""

    kind = "st"
    imposed_speed = True  # vx is what set_vx last imposed (the scenario's speed)
    extra_series: tuple[str, ...] = ()
    event = None  # it has no valid range to leave: vx is imposed and at least MIN_VX

    def __init__(self, params: VehicleParams, *, vx: float | None = None) -> None:
        self.params = params
        self._front = make_tyre(params.tyre_model, params.cf, params.mu, params.fzf)
        self._rear = make_tyre(params.tyre_model, params.cr0, params.mu, params.fzr)
        front, rear = self._front, self._rear
        self._core = SingleTrack(params.lf, params.lr, params.m, params.iz, params.steer_lag, params.steer_rate_max,
                                 _check_vx(params.vx if vx is None else vx), front.MODEL, front.coef, front.fmax,
                                 rear.MODEL, rear.coef, rear.fmax)
        self._limit, self._step = params.steer_max, params.dt
        self._delta_cmd = 0.0
        self._outputs: PlantOutputs | None = None

    def set_motion(self, vy: float, r: float, delta: float) -> None:
        """Put the plant in this lateral motion (m/s, rad/s, road-wheel rad), e.g. to linearise it around it."""
        core = self._core
        core.vy, core.r, core.delta = finite("vy", vy), finite("r", r), finite("delta", delta)
        self._outputs = None

    def set_vx(self, vx: float) -> None:
        """Change the imposed longitudinal speed (m/s) from now on."""
        self._core.vx = _check_vx(vx)
        self._outputs = None

    def tick_reference(self, params: VehicleParams) -> float:
        """What :meth:`run_ticks` computes the reference from: its denominator at the imposed speed."""
        return reference_denominator(self.vx, params)

    def run_ticks(self, t_ns: int, last_ns: int, tick_ns: int, segment_rows: tuple[tuple[float, ...], ...],
                  ref_denominator: float, stats: TrackingStats) -> int:
        """:meth:`advance_and_sample` at every tick t_ns, t_ns + tick_ns, … up to ``last_ns`` (integer ns) against
        the yaw-rate reference vx·δ_sw/``ref_denominator`` of the steering request δ_sw of ``segment_rows`` (a
        :class:`~canhil.vehicle.manoeuvres.Manoeuvre`'s), the command held: the vehicle ECU's ticks while a
        controller steers, in one compiled call. Returns the time of the next tick."""
        next_ns = self._core.run_ticks(t_ns, last_ns, tick_ns, self.params.dt, _TIME_EPS, segment_rows,
                                       ref_denominator, stats)
        if next_ns != t_ns:
            self._outputs = None
        return next_ns

    def extra_values(self) -> tuple[float, ...]:
        return ()
