"""The inner force loop: front lateral force demand Fyf → road-wheel angle δf, inside the controller ECU.

Two kinds (``settings["kind"]``):

* ``"pi"`` — the paper's eq. (49) on the force error e = Fyf_demand − Fyf_actual: δf = p1·e + p2·∫e, with an
  optional feed-forward δ_ff = Fyf_demand/Cf (``feedforward``). Fyf_actual arrives over CAN, one or more task
  periods old. The default gains (:func:`default_inner`) put p2·Cf = 12 s⁻¹ and p1·Cf = 0.1: at a 10 ms period
  with the 20 ms steering lag, the force loop's discrete poles stay well damped (ζ ≈ 0.9 with the measurement
  two periods old, ≈ 0.7 with three), and faster integral action rings. Closed around the plant with the H∞
  law, the pure eq. (49) loop tracks the demand at least as well as with the feed-forward (the feed-forward
  acts on the linear tyre's inverse and so overshoots the vehicle's own slip response), so it is off.
* ``"inversion"`` — δf = α_f⁻¹(Fyf_demand) + atan((vy + lf·r)/vx), the tyre model inverted. Ideal, but it
  needs vy and the tyre's inverse (``slip_for_force``: force → front slip α_f = δf − atan((vy + lf·r)/vx),
  passed in by the caller so that control does not import the vehicle model).

The demand given to either is already clamped to ±u_max by the law. The integral stops while the output is
at ``delta_max`` (when given) and while no force measurement has arrived yet.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from canhil.errors import InputError

INNER_KINDS = ("pi", "inversion")
PI_PROPORTIONAL = 0.1  # p1·Cf (dimensionless)
PI_INTEGRAL_RATE = 12.0  # p2·Cf, 1/s
PI_PERIOD = 0.01  # the task period (s) the gains were checked for


def default_inner(cf_front: float) -> dict[str, Any]:
    """The eq. (49) settings for a front axle of cornering stiffness ``cf_front`` (N/rad)."""
    _require_positive("cf_front", cf_front)
    return {"kind": "pi", "p1": PI_PROPORTIONAL / cf_front, "p2": PI_INTEGRAL_RATE / cf_front,
            "feedforward": False, "period_s": PI_PERIOD}


class InnerLoop(Protocol):
    def reset(self) -> None: ...

    def update(self, fyf_demand: float, fyf_actual: float | None, r: float, vy: float | None, vx: float,
               dt: float) -> float: ...


def validate_inner(settings: Any) -> dict[str, Any]:
    """A checked copy of the inner-loop settings; InputError names the bad key."""
    if not isinstance(settings, dict):
        raise InputError(f"inner-loop settings must be an object, got {type(settings).__name__}")
    kind = settings.get("kind")
    if kind not in INNER_KINDS:
        raise InputError(f"'kind' must be one of {', '.join(INNER_KINDS)}, got {kind!r}")
    out = dict(settings)
    if kind == "pi":
        for name in ("p1", "p2"):
            value = settings.get(name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value > 0):
                raise InputError(f"{name!r} must be a positive number, got {value!r}")
        feedforward = settings.get("feedforward", False)
        if not isinstance(feedforward, bool):
            raise InputError(f"'feedforward' must be true or false, got {feedforward!r}")
        out["feedforward"] = feedforward
    period = settings.get("period_s")
    if period is not None and (isinstance(period, bool) or not isinstance(period, (int, float))
                               or not (math.isfinite(period) and period > 0)):
        raise InputError(f"'period_s' must be a positive number of seconds, got {period!r}")
    return out


def _clip(value: float, limit: float | None) -> float:
    return value if limit is None else min(limit, max(-limit, value))


class PiForceLoop:
    """Eq. (49) with the optional feed-forward of the module docstring."""

    def __init__(self, p1: float, p2: float, *, cf_front: float, feedforward: bool = False,
                 delta_max: float | None = None) -> None:
        self.p1, self.p2, self.cf = p1, p2, cf_front
        self.feedforward, self.delta_max = feedforward, delta_max
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def update(self, fyf_demand: float, fyf_actual: float | None, r: float, vy: float | None, vx: float,
               dt: float) -> float:
        _require_positive("vx", vx)
        _require_positive("dt", dt)
        ff = fyf_demand / self.cf if self.feedforward else 0.0
        if fyf_actual is None:  # no measurement yet: feed-forward and the integral held
            return _clip(ff + self.p2 * self.integral, self.delta_max)
        error = fyf_demand - fyf_actual
        held = ff + self.p1 * error + self.p2 * self.integral
        if self.delta_max is None or abs(held) < self.delta_max or error * held < 0:
            self.integral += error * dt  # not integrated while at the limit and pushing into it
        return _clip(ff + self.p1 * error + self.p2 * self.integral, self.delta_max)


class TyreInversion:
    """δf = α_f⁻¹(Fyf_demand) + atan((vy + lf·r)/vx)."""

    def __init__(self, slip_for_force: Callable[[float], float], *, lf: float,
                 delta_max: float | None = None) -> None:
        self.slip_for_force, self.lf, self.delta_max = slip_for_force, lf, delta_max

    def reset(self) -> None:
        pass

    def update(self, fyf_demand: float, fyf_actual: float | None, r: float, vy: float | None, vx: float,
               dt: float) -> float:
        if vy is None:
            raise InputError("the tyre-inversion inner loop needs the lateral velocity vy")
        _require_positive("vx", vx)
        alpha = self.slip_for_force(fyf_demand)
        if not math.isfinite(alpha):
            raise InputError(f"the tyre inverse gave a non-finite slip for Fyf = {fyf_demand!r} N")
        return _clip(alpha + math.atan((vy + self.lf * r) / vx), self.delta_max)


def _require_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be positive, got {value!r}")


def make_inner_loop(settings: dict[str, Any], *, cf_front: float, lf: float,
                    slip_for_force: Callable[[float], float] | None = None,
                    delta_max: float | None = None) -> InnerLoop:
    """The inner loop that ``settings`` describe; ``delta_max`` is an optional output clamp (rad)."""
    settings = validate_inner(settings)
    _require_positive("cf_front", cf_front)
    _require_positive("lf", lf)
    if settings["kind"] == "pi":
        return PiForceLoop(settings["p1"], settings["p2"], cf_front=cf_front,
                           feedforward=settings["feedforward"], delta_max=delta_max)
    if slip_for_force is None:
        raise InputError("the tyre-inversion inner loop needs a tyre inverse (slip_for_force)")
    return TyreInversion(slip_for_force, lf=lf, delta_max=delta_max)
