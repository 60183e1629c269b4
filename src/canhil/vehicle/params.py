"""Every vehicle parameter in one record.

Defaults are the paper's Table 1 (Wang et al. 2016) plus the choices the paper leaves open, each documented:

* ``cf`` (front cornering stiffness) is not given; it is chosen so that the linear model's stability factor
  equals ``kus`` = 0.002 s²/m², which makes the reference r_d the car's own steady-state yaw gain.
* ``u1max`` = 1125 N is read by default as the limit on the front *axle* force Fyf (the paper's model input).
  The other reading, a per-wheel limit (μ·m·g/4), doubles the axle limit; ``u_max_reading`` selects it and
  :attr:`VehicleParams.u_max` is the axle limit the controller enforces under either reading.
"""

from __future__ import annotations

import math
from typing import Any

from canhil.errors import InputError
from canhil.record import Frozen

G = 9.81


_FORMER_FIELDS = frozenset({"tau_max"})


def _is_number(value: Any) -> bool:
    """A finite real number (not a bool, not NaN or infinity)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _front_stiffness_for_kus(m: float, lf: float, lr: float, cr: float, kus: float) -> float:
    """Cf such that K = m/l²·(lr/Cf − lf/Cr) equals kus."""
    l = lf + lr
    return lr / (kus * l * l / m + lf / cr)


class VehicleParams(Frozen):
    """Single-track vehicle, tyres, actuator and the design limits (SI units: kg, m, s, rad, N)."""

    __slots__ = _fields = ("m", "iz", "lf", "lr", "half_track", "vx", "mu", "cr0", "cr_uncertainty", "kus", "cf",
                           "u1max", "u_max_reading", "tyre_model", "steer_rate_max", "steer_lag", "steer_max", "dt")
    m: float  # mass
    iz: float  # yaw inertia, kg·m²
    lf: float  # CG to front axle
    lr: float  # CG to rear axle
    half_track: float
    vx: float  # longitudinal speed (constant unless a manoeuvre varies it)
    mu: float  # tyre-road friction
    cr0: float  # nominal rear local cornering stiffness, N/rad
    cr_uncertainty: float  # C̃r = C̃r0·(1 + λ·0.4), |λ| ≤ 1
    kus: float  # stability factor used by the reference r_d, s²/m²
    cf: float  # front cornering stiffness; 0 → derived from kus (see module docstring)
    u1max: float  # the paper's front lateral force limit, N
    u_max_reading: str  # "axle": u1max bounds Fyf; "wheel": u1max per wheel, Fyf bound 2·u1max
    tyre_model: str  # "fiala" (brush) or "pacejka"
    steer_rate_max: float  # steering actuator rate limit at the road wheel, rad/s
    steer_lag: float  # steering actuator first-order lag, s (a fast steer-by-wire actuator)
    steer_max: float  # road-wheel angle limit, rad
    dt: float  # plant integration step (RK4), s

    def __init__(self, m: float = 1500.0, iz: float = 2500.0, lf: float = 1.3, lr: float = 1.4,
                 half_track: float = 0.8, vx: float = 30.0, mu: float = 0.3, cr0: float = 45000.0,
                 cr_uncertainty: float = 0.4, kus: float = 0.002, cf: float = 0.0, u1max: float = 1125.0,
                 u_max_reading: str = "axle", tyre_model: str = "fiala", steer_rate_max: float = 1.0,
                 steer_lag: float = 0.005, steer_max: float = 0.35, dt: float = 0.001) -> None:
        self._assign(locals())
        self._check()

    def _check(self) -> None:
        for name in ("m", "iz", "lf", "lr", "half_track", "vx", "cr0", "kus", "u1max",
                     "steer_rate_max", "steer_max", "dt"):
            value = getattr(self, name)
            if not (_is_number(value) and value > 0):
                raise InputError(f"vehicle parameter {name!r} must be positive, got {value!r}")
        for name in ("mu", "cr_uncertainty", "steer_lag", "cf"):
            value = getattr(self, name)
            if not (_is_number(value) and value >= 0):
                raise InputError(f"vehicle parameter {name!r} must be non-negative, got {value!r}")
        if not self.mu > 0:
            raise InputError(f"vehicle parameter 'mu' must be positive, got {self.mu!r}")
        if self.cr_uncertainty >= 1:
            raise InputError("vehicle parameter 'cr_uncertainty' must be below 1 (stiffness stays positive)")
        if self.steer_max >= math.pi / 2:
            raise InputError(f"vehicle parameter 'steer_max' must be below pi/2 rad, got {self.steer_max!r}")
        if self.u_max_reading not in ("axle", "wheel"):
            raise InputError("vehicle parameter 'u_max_reading' must be 'axle' or 'wheel', "
                             f"got {self.u_max_reading!r}")
        if self.tyre_model not in ("fiala", "pacejka"):
            raise InputError("vehicle parameter 'tyre_model' must be 'fiala' or 'pacejka', "
                             f"got {self.tyre_model!r}")
        if self.cf == 0.0:
            cf = _front_stiffness_for_kus(self.m, self.lf, self.lr, self.cr0, self.kus)
            object.__setattr__(self, "cf", cf)

    @property
    def l(self) -> float:  # noqa: E743 - wheelbase, the paper's symbol
        return self.lf + self.lr

    @property
    def fzf(self) -> float:
        """Static front axle load."""
        return self.m * G * self.lr / self.l

    @property
    def fzr(self) -> float:
        """Static rear axle load."""
        return self.m * G * self.lf / self.l

    @property
    def u_max(self) -> float:
        """The Fyf limit the controller enforces (axle force), under the chosen reading of u1max."""
        return self.u1max if self.u_max_reading == "axle" else 2.0 * self.u1max

    def replace(self, **changes: Any) -> VehicleParams:
        """A copy with some fields changed (re-validated; ``cf`` is re-derived unless given)."""
        if "cf" not in changes and any(k in changes for k in ("m", "lf", "lr", "cr0", "kus")):
            changes["cf"] = 0.0
        return super().replace(**changes)

    def to_dict(self) -> dict[str, Any]:
        return self._field_values()

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VehicleParams:
        # Controller files written before the delay bound τ̄ moved out of the vehicle carry it here as well;
        # the file's own top-level tau_max is the one that counts.
        data = {k: v for k, v in data.items() if k not in _FORMER_FIELDS}
        known = set(cls._fields)
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"unknown vehicle parameter(s): {', '.join(unknown)}")
        return cls(**data)
