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
from dataclasses import dataclass
from typing import NamedTuple

from canhil.errors import InputError
from canhil.vehicle.params import VehicleParams


# The steering segments are NamedTuples, not dataclasses like Manoeuvre: immutable records as well, and creating
# one costs next to nothing at import, where each dataclass costs every start that loads this module ~0.7 ms.
class Sine(NamedTuple):
    """``periods`` periods of amplitude·sin(2π(t − start)/period) from ``start`` on; zero elsewhere."""

    start: float
    period: float
    amplitude: float  # rad
    periods: float = 1.0

    def __call__(self, t: float) -> float:
        tau = t - self.start
        if tau < 0.0 or tau > self.periods * self.period:
            return 0.0
        return self.amplitude * math.sin(2.0 * math.pi * tau / self.period)


class Step(NamedTuple):
    """``amplitude`` from ``start`` on (the actuator's rate limit and lag shape the real edge)."""

    start: float
    amplitude: float  # rad

    def __call__(self, t: float) -> float:
        return self.amplitude if t >= self.start else 0.0


class Chirp(NamedTuple):
    """amplitude·sin(φ(t)) on [start, end] with the frequency rising linearly from f0 to f1 (Hz)."""

    start: float
    end: float
    amplitude: float  # rad
    f0: float
    f1: float

    def __call__(self, t: float) -> float:
        tau = t - self.start
        span = self.end - self.start
        if tau < 0.0 or tau > span:
            return 0.0
        phase = 2.0 * math.pi * (self.f0 * tau + 0.5 * (self.f1 - self.f0) * tau * tau / span)
        return self.amplitude * math.sin(phase)


Segment = Sine | Step | Chirp


@dataclass(frozen=True)
class Manoeuvre:
    """A named open-loop driver input: steering request δ_sw(t) and speed vx(t) = vx + accel·t."""

    name: str
    title: str
    duration: float  # s
    vx: float  # m/s at t = 0
    mu: float  # road friction of the scenario
    segments: tuple[Segment, ...]
    accel: float = 0.0  # m/s², for slowly varying speed

    def __post_init__(self) -> None:
        for field_name in ("duration", "vx", "mu"):
            value = getattr(self, field_name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"manoeuvre {self.name!r}: {field_name!r} must be positive, got {value!r}")
        if not self.vx + self.accel * self.duration > 0:
            raise InputError(f"manoeuvre {self.name!r}: the speed must stay positive over the run")

    def steer(self, t: float) -> float:
        """δ_sw(t), the driver's front-wheel steering request (rad)."""
        total = 0.0  # the segments in order, as sum() adds them; a loop, not a generator: this runs every 1 ms
        for segment in self.segments:
            total += segment(t)
        return total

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
    return vx * delta_sw / (params.l * (1.0 + params.kus * vx * vx))
