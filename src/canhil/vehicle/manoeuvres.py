"""Driver steering manoeuvres and the yaw-rate reference r_d of the paper's eq. (50).

δ_sw(t) is the driver's front-wheel steering request in rad. Each manoeuvre is a table of steering segments
that are summed, so a new manoeuvre is a new table row, not new code. The single and double lane changes are
read from the paper's figures (vx = 30 m/s, μ = 0.3):

* slc: 1.5°·sin(2π(t − 1)/3) on [1, 4] s, 6 s run;
* dlc: one +1° sine period on [1, 5] s, then one −1° period on [5, 9] s, 10 s run.

The step steer (0.5° from 1 s) and the sine sweep (0.5°, 0.2 → 2 Hz linear chirp over [1, 11] s) are our
choices: small enough that on μ = 0.3 the tyres stay mostly linear, so they show the car's own response.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from canhil._core import steering
from canhil.errors import InputError
from canhil.record import Frozen
from canhil.vehicle.params import VehicleParams


# The steering segments are NamedTuples (immutable, unchecked: they are only built here). Their values are
# computed in the compiled core (canhil._core.steering, from each segment's row): the vehicle ECU asks for the
# steering request every emulated millisecond.
class Sine(NamedTuple):
    """``periods`` periods of amplitude·sin(2π(t − start)/period) from ``start`` on; zero elsewhere."""

    start: float
    period: float
    amplitude: float  # rad
    periods: float = 1.0

    def row(self) -> tuple[float, ...]:
        return (0, self.start, self.period, self.amplitude, self.periods, 0.0)


class Step(NamedTuple):
    """``amplitude`` from ``start`` on (the actuator's rate limit and lag shape the real edge)."""

    start: float
    amplitude: float  # rad

    def row(self) -> tuple[float, ...]:
        return (1, self.start, self.amplitude, 0.0, 0.0, 0.0)


class Chirp(NamedTuple):
    """amplitude·sin(2π(f0·τ + (f1 − f0)·τ²/(2·(end − start)))), τ = t − start, on [start, end]: the frequency
    rises linearly from f0 to f1 (Hz)."""

    start: float
    end: float
    amplitude: float  # rad
    f0: float
    f1: float

    def row(self) -> tuple[float, ...]:
        return (2, self.start, self.end, self.amplitude, self.f0, self.f1)


Segment = Sine | Step | Chirp


class Manoeuvre(Frozen):
    """A named open-loop driver input: steering request δ_sw(t) and speed vx(t) = vx + accel·t."""

    _fields = ("name", "title", "duration", "vx", "mu", "segments", "accel")
    __slots__ = (*_fields, "segment_rows")
    name: str
    title: str
    duration: float  # s
    vx: float  # m/s at t = 0
    mu: float  # road friction of the scenario
    segments: tuple[Segment, ...]
    accel: float  # m/s², for slowly varying speed
    segment_rows: tuple[tuple[float, ...], ...]  # the segments as the core reads them; no field

    def __init__(self, name: str, title: str, duration: float, vx: float, mu: float, segments: tuple[Segment, ...],
                 accel: float = 0.0) -> None:
        self._assign(locals())
        for field_name in ("duration", "vx", "mu"):
            value = getattr(self, field_name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"manoeuvre {self.name!r}: {field_name!r} must be positive, got {value!r}")
        if not self.vx + self.accel * self.duration > 0:
            raise InputError(f"manoeuvre {self.name!r}: the speed must stay positive over the run")
        object.__setattr__(self, "segment_rows", tuple(s.row() for s in self.segments))

    def steer(self, t: float) -> float:
        """δ_sw(t), the driver's front-wheel steering request (rad): the segments' values summed in order."""
        return steering(self.segment_rows, t)

    def speed(self, t: float) -> float:
        """vx(t) in m/s."""
        return self.vx + self.accel * t

    def params_for(self, params: VehicleParams) -> VehicleParams:
        """The vehicle parameters with this scenario's speed and friction."""
        return params.replace(vx=self.vx, mu=self.mu)


_DEG = math.pi / 180.0

MANOEUVRES: dict[str, Manoeuvre] = {
    m.name: m
    for m in (
        Manoeuvre("slc", "single lane change", 6.0, 30.0, 0.3, (Sine(1.0, 3.0, 1.5 * _DEG),)),
        Manoeuvre("dlc", "double lane change", 10.0, 30.0, 0.3,
                  (Sine(1.0, 4.0, 1.0 * _DEG), Sine(5.0, 4.0, -1.0 * _DEG))),
        Manoeuvre("step", "step steer", 5.0, 30.0, 0.3, (Step(1.0, 0.5 * _DEG),)),
        Manoeuvre("sweep", "sine sweep 0.2-2 Hz", 12.0, 30.0, 0.3, (Chirp(1.0, 11.0, 0.5 * _DEG, 0.2, 2.0),)),
    )
}


def get_manoeuvre(name: str) -> Manoeuvre:
    """The built-in manoeuvre called ``name``; an unknown name raises InputError listing the known ones."""
    try:
        return MANOEUVRES[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown scenario {name!r} (known: {', '.join(sorted(MANOEUVRES))})") from None


def yaw_rate_reference(delta_sw: float, vx: float, params: VehicleParams) -> float:
    """r_d = vx·δ_sw / (l·(1 + kus·vx²)), eq. (50): the linear car's steady yaw rate (rad/s).

    The lateral-velocity reference of the paper is zero, so it needs no function.
    """
    return vx * delta_sw / reference_denominator(vx, params)


def reference_denominator(vx: float, params: VehicleParams) -> float:
    """l·(1 + kus·vx²), the denominator of :func:`yaw_rate_reference` at the speed vx."""
    return params.l * (1.0 + params.kus * vx * vx)
