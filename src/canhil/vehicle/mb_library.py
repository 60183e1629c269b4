"""The library's own MB in Python: the reference the compiled plant is checked against, and the anchor its
benchmark measures it by.

:func:`library_derivatives` is ``vehiclemodels.vehicle_dynamics_mb`` itself, given a parameter object built
from an :class:`~canhil.vehicle.mb_params.MbParams`. The library has one tyre set for all four wheels; the
paper's car in MB form has one per axle. For such a set the library's function runs with its own code and a
tyre module that hands each call the set of its axle: the library evaluates each tyre formula once per wheel in
the order left front, right front, left rear, right rear (its variable names say so), and the wrapper counts
the calls (it checks that there were four of each). :func:`reference_run` integrates it with scipy's
``solve_ivp`` at tight tolerances, with canhil's actuator and cruise controller written out again as the
equations the plant's docstring states.
"""

from __future__ import annotations

import types
from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Any

from canhil.errors import InputError
from canhil.vehicle.mb_params import MbParams
from canhil.vehicle.multibody import CRUISE_KI, CRUISE_KP, MultiBodyPlant

Derivatives = Callable[[Sequence[float], Sequence[float]], list[float]]
_FORMULAS = ("formula_longitudinal", "formula_lateral", "formula_longitudinal_comb", "formula_lateral_comb")


def library_params(mb: MbParams, tyre: str = "front") -> SimpleNamespace:
    """The set as the library's functions read it (``p.a``, ``p.steering.v_max``, ``p.tire.p_ky1`` ...)."""
    g = mb.groups
    return SimpleNamespace(**g["body"], steering=SimpleNamespace(**g["steering"]),
                           longitudinal=SimpleNamespace(**g["longitudinal"]), tire=SimpleNamespace(**g[tyre]))


class _PerAxleTyres:
    """The library's tyre module, each formula given the front set for its first two calls of an evaluation
    (left and right front) and the rear set for the next two."""

    def __init__(self, front: SimpleNamespace, rear: SimpleNamespace) -> None:
        import vehiclemodels.utils.tire_model as tyres

        self._sets = (front, front, rear, rear)
        self.calls = dict.fromkeys(_FORMULAS, 0)
        for name in _FORMULAS:
            setattr(self, name, self._per_axle(name, getattr(tyres, name)))

    def _per_axle(self, name: str, formula: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            wheel = self.calls[name]
            self.calls[name] = wheel + 1
            return formula(*args[:-1], self._sets[wheel])
        return call


def library_derivatives(mb: MbParams, *, per_axle: bool | None = None) -> Derivatives:
    """``f(x, u)``: the library's ``vehicle_dynamics_mb`` with this set, with per-axle tyres where they differ
    (``per_axle``: always or never)."""
    from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

    p = library_params(mb)
    if not (per_axle if per_axle is not None else mb.groups["front"] != mb.groups["rear"]):
        return lambda x, u: vehicle_dynamics_mb(list(x), list(u), p)
    tyres = _PerAxleTyres(library_params(mb, "front").tire, library_params(mb, "rear").tire)
    function = types.FunctionType(vehicle_dynamics_mb.__code__, {**vehicle_dynamics_mb.__globals__,
                                                                  "tireModel": tyres})

    def f(x: Sequence[float], u: Sequence[float]) -> list[float]:
        tyres.calls = dict.fromkeys(_FORMULAS, 0)
        out = function(list(x), list(u), p)
        if any(n != 4 for n in tyres.calls.values()):
            raise RuntimeError(f"vehicle_dynamics_mb called its tyre formulas {tyres.calls}, not 4 times each")
        return out
    return f


def actuator_rate(delta: float, target: float, lag: float, rate: float) -> float:
    """dδ/dt = clip((target − δ)/lag, ±rate): the actuator as an equation."""
    if lag == 0.0:
        return rate if target > delta else (-rate if target < delta else 0.0)
    return max(-rate, min(rate, (target - delta) / lag))


def reference_run(plant: MultiBodyPlant, commands: Sequence[tuple[float, float]], *, rtol: float = 1e-10,
                  atol: float = 1e-12, method: str = "LSODA") -> list[tuple[float, list[float]]]:
    """The library's MB from ``plant``'s state and time through ``commands`` ((t, road-wheel demand) in time
    order, each held until the next; the last one's t ends the run), integrated by ``solve_ivp`` over each
    interval; the state (30 numbers, as :attr:`MultiBodyPlant.state`) at each command instant."""
    from scipy.integrate import solve_ivp

    f = library_derivatives(plant.mb)
    core = plant._core
    lag, rate, limit = plant.params.steer_lag, core.steer_rate, plant._limit
    v0, accel = core.v0, core.accel
    y, t = list(plant.state), plant.t
    target = core.target
    out = []

    def rhs(time: float, state: Sequence[float]) -> list[float]:
        x = list(state[:29])
        v_error = v0 + accel * time - x[3]
        u = [actuator_rate(x[2], target, lag, rate), accel + CRUISE_KP * v_error + CRUISE_KI * state[29]]
        return [*f(x, u), v_error]

    for t_next, demand in commands:
        if t_next > t:
            sol = solve_ivp(rhs, (t, t_next), y, method=method, rtol=rtol, atol=atol)
            if not sol.success:
                raise InputError(f"reference integration failed at t = {t:g} s: {sol.message}")
            y, t = [float(v) for v in sol.y[:, -1]], t_next
        out.append((t, list(y)))
        target = min(limit, max(-limit, demand))
    return out
