"""Saturating lateral tyre (axle) force models: Fiala's brush model and a Pacejka magic formula.

Sign convention: Fy = +C·α in the linear range, with the slip angles of the single-track plant
α_f = δ − atan((vy + lf·r)/vx) and α_r = −atan((vy − lr·r)/vx), so a positive slip pushes the axle to the
left. Both models peak at exactly μ·Fz; the brush model stays there beyond its sliding slip, the magic
formula falls off slowly towards sin(C·π/2)·μ·Fz.

The magic formula uses the lateral shape factor C = 1.3 (Pacejka's usual passenger-car value) and curvature
E = 0, which keeps both the curve and its inverse in closed form; its peak then lies at 3.4·μ·Fz/Cα, close
to the brush model's 3·μ·Fz/Cα, so the two models describe a similar tyre.

Both are written by hand: each is two lines of algebra, and the plant calls them four times per RK4 step, so
the force lives in C (``canhil._core``, with the plant's step); these classes validate and invert.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

from canhil._core import PACEJKA_SHAPE, TYRE_FIALA, TYRE_PACEJKA, tyre_force
from canhil.errors import InputError

_PACEJKA_PEAK_ARG = math.tan(math.pi / (2.0 * PACEJKA_SHAPE))  # B·α at the force peak


class Tyre(ABC):
    """One axle's tyre characteristic: validated once, then ``force`` / ``slip`` are cheap per call."""

    __slots__ = ("c_alpha", "mu", "fz", "fmax", "peak_slip", "coef")
    MODEL: int  # the model's number in canhil._core

    def __init__(self, c_alpha: float, mu: float, fz: float) -> None:
        for name, value in (("c_alpha", c_alpha), ("mu", mu), ("fz", fz)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"tyre parameter {name!r} must be positive, got {value!r}")
        self.c_alpha = float(c_alpha)
        self.mu = float(mu)
        self.fz = float(fz)
        self.fmax = self.mu * self.fz
        self.peak_slip = self._setup()

    @abstractmethod
    def _setup(self) -> float:
        """Precompute the model's constant ``coef``; return the slip angle at the force peak."""

    def force(self, alpha: float) -> float:
        """Lateral force (N) at slip angle ``alpha`` (rad)."""
        return tyre_force(self.MODEL, self.coef, self.fmax, alpha)

    def slip(self, fy: float) -> float:
        """Slip angle giving ``fy`` on the unsaturated branch; |fy| ≥ μ·Fz gives the slip at the peak."""
        if abs(fy) >= self.fmax:
            return math.copysign(self.peak_slip, fy)
        return self._slip_below_peak(fy)

    @abstractmethod
    def _slip_below_peak(self, fy: float) -> float:
        """Inverse of :meth:`force` for |fy| < μ·Fz."""


class FialaTyre(Tyre):
    """Brush model with one friction coefficient: Fy = μFz·(1 − (1 − z)³)·sign(z), z = Cα·tan α / (3μFz)."""

    __slots__ = ()
    MODEL = TYRE_FIALA

    def _setup(self) -> float:
        self.coef = self.c_alpha / (3.0 * self.fmax)  # k
        return math.atan(1.0 / self.coef)

    def _slip_below_peak(self, fy: float) -> float:
        z = 1.0 - (1.0 - abs(fy) / self.fmax) ** (1.0 / 3.0)
        return math.copysign(math.atan(z / self.coef), fy)


class PacejkaTyre(Tyre):
    """Magic formula Fy = D·sin(C·atan(B·α)), D = μFz, B = Cα/(C·D) so the slope at zero slip is Cα."""

    __slots__ = ()
    MODEL = TYRE_PACEJKA

    def _setup(self) -> float:
        self.coef = self.c_alpha / (PACEJKA_SHAPE * self.fmax)  # B
        return _PACEJKA_PEAK_ARG / self.coef

    def _slip_below_peak(self, fy: float) -> float:
        return math.tan(math.asin(fy / self.fmax) / PACEJKA_SHAPE) / self.coef


TYRE_MODELS: dict[str, type[Tyre]] = {"fiala": FialaTyre, "pacejka": PacejkaTyre}


def make_tyre(model: str, c_alpha: float, mu: float, fz: float) -> Tyre:
    """The tyre of the named model; an unknown name raises InputError listing the known ones."""
    try:
        cls = TYRE_MODELS[model]
    except (KeyError, TypeError):
        raise InputError(f"unknown tyre model {model!r} (known: {', '.join(sorted(TYRE_MODELS))})") from None
    return cls(c_alpha, mu, fz)


def lateral_force(alpha: float, c_alpha: float, mu: float, fz: float, model: str = "fiala") -> float:
    """Lateral axle force (N) at slip angle ``alpha`` (rad); Fy ≈ c_alpha·alpha for small slip."""
    return make_tyre(model, c_alpha, mu, fz).force(alpha)


def slip_for_force(fy: float, c_alpha: float, mu: float, fz: float, model: str = "fiala") -> float:
    """Slip angle (rad) producing ``fy`` on the unsaturated branch; |fy| ≥ mu·fz → the slip at the peak.

    The tyre inversion of an inner force loop: δf = slip_for_force(Fyf_cmd, …) + atan((vy + lf·r)/vx).
    """
    return make_tyre(model, c_alpha, mu, fz).slip(fy)
