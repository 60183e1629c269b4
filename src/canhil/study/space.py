"""The parameters a study can vary, how a range is written, and the points of a grid or a random sample.

``NAME=v1,v2,...`` lists values; ``NAME=lo:hi:n`` is n evenly spaced values (grid) and ``NAME=lo:hi`` a
uniform range (random sample only; whole numbers for integer parameters). A point holds a value for every
parameter (the defaults where the study does not vary it), so each result row carries all its inputs.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from canhil.codesign.design import DEFAULT_LAW
from canhil.control.law import LAWS
from canhil.errors import CanhilError, InputError
from canhil.vehicle.manoeuvres import MANOEUVRES
from canhil.vehicle.mb_params import SET_NAMES
from canhil.vehicle.plants import parse_plant


@dataclass(frozen=True)
class Parameter:
    kind: type  # int, float or str
    default: Any
    description: str
    check: Callable[[Any], bool] = lambda v: True
    rule: str = ""


def _positive(v: Any) -> bool:
    return v > 0


def _plant_name(v: str) -> bool:
    """A plant a study can vary: not an FMU, whose car the study's car parameters (lam, mu, vx) do not reach as
    they reach st's and mb's, and whose content a point's key (its inputs) would not name (docs/plants.md)."""
    try:
        return parse_plant(v).kind != "fmu"
    except CanhilError:  # an unknown kind or set
        return False


PARAMETERS: dict[str, Parameter] = {
    "bitrate": Parameter(int, 125_000, "bus bit rate, bit/s", _positive, "a positive whole number"),
    "phasing": Parameter(str, "synchronous", "restbus phasing", lambda v: v in ("synchronous", "random"),
                         "synchronous or random"),
    "seed": Parameter(int, 1, "restbus seed (phasing offsets, payloads)", lambda v: v >= 0, ">= 0"),
    "load_scale": Parameter(float, 1.0, "restbus message rates multiplied by this", _positive, "> 0"),
    "controller_period_s": Parameter(float, 0.01, "controller task period, s", _positive, "> 0"),
    "sensor_period_s": Parameter(float, 0.01, "sensor period, s", _positive, "> 0"),
    "tau_s": Parameter(float, None, "delay bound the law is synthesised for, s (none: the packaged controller)",
                       _positive, "> 0"),
    "mu": Parameter(float, 0.3, "road friction", _positive, "> 0"),
    "vx": Parameter(float, 30.0, "vehicle speed, m/s (the design stays at 30 m/s)", lambda v: v >= 1, ">= 1"),
    "lam": Parameter(float, 0.0, "rear cornering stiffness: Cr = Cr0 (1 + 0.4 lam)", lambda v: -2.5 < v < 10,
                     "in (-2.5, 10): the stiffness stays positive"),
    "manoeuvre": Parameter(str, "slc", "manoeuvre", lambda v: v in MANOEUVRES, "one of " + ", ".join(MANOEUVRES)),
    "law": Parameter(str, DEFAULT_LAW, "control law", lambda v: v in LAWS, "one of " + ", ".join(LAWS)),
    "plant": Parameter(str, "st", "the plant: st, mb or mb:SET (canhil.vehicle.plants)", _plant_name,
                       "st, mb or mb:" + "|".join(SET_NAMES) + " (an FMU plant is not a study parameter: see "
                       "docs/plants.md)"),
}
INPUTS = tuple(PARAMETERS)


@dataclass(frozen=True)
class Range:
    name: str
    values: tuple[Any, ...] | None = None  # a list
    low: float | None = None  # or lo:hi[:n]
    high: float | None = None
    count: int | None = None

    def grid(self) -> tuple[Any, ...]:
        if self.values is not None:
            return self.values
        if self.count is None:
            raise InputError(f"parameter {self.name!r}: a grid needs lo:hi:n (n values), got lo:hi")
        kind = PARAMETERS[self.name].kind
        if self.count == 1:
            return (_cast(kind, self.low),)
        step = (self.high - self.low) / (self.count - 1)
        return tuple(_cast(kind, self.low + i * step) for i in range(self.count))

    def draw(self, rng: Any) -> Any:
        if self.values is not None:
            return self.values[int(rng.integers(len(self.values)))]
        kind = PARAMETERS[self.name].kind
        if kind is int:
            return int(rng.integers(int(self.low), int(self.high) + 1))
        return _cast(float, float(rng.uniform(self.low, self.high)))


def _cast(kind: type, value: Any) -> Any:
    if kind is int:
        return int(round(value))
    return float(f"{value:.12g}")  # 0.30000000000000004 → 0.3: the same point however it was spelt


def _value(name: str, text: str) -> Any:
    p = PARAMETERS[name]
    try:
        value = p.kind(text) if p.kind is not int else int(text, 0)
    except ValueError:
        raise InputError(f"parameter {name!r}: {text!r} is not a {p.kind.__name__}") from None
    if p.kind is float:
        if not math.isfinite(value):
            raise InputError(f"parameter {name!r}: {text!r} is not finite")
        value = _cast(float, value)
    if not p.check(value):
        raise InputError(f"parameter {name!r}: {text!r} must be {p.rule}")
    return value


def parse_range(text: str) -> Range:
    """``NAME=SPEC`` → a Range; unknown names, empty or reversed ranges are one-line errors."""
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep:
        raise InputError(f"--param {text!r}: write NAME=VALUES (e.g. mu=0.3,0.6 or mu=0.3:1.0:8)")
    if name not in PARAMETERS:
        raise InputError(f"unknown parameter {name!r} (known: {', '.join(PARAMETERS)})")
    spec = spec.strip()
    if not spec:
        raise InputError(f"parameter {name!r}: empty range")
    if ":" in spec:
        if PARAMETERS[name].kind is str:
            raise InputError(f"parameter {name!r} takes a list of values, not a range")
        parts = spec.split(":")
        if len(parts) not in (2, 3):
            raise InputError(f"parameter {name!r}: a range is lo:hi or lo:hi:n, got {spec!r}")
        low, high = _value(name, parts[0]), _value(name, parts[1])
        count = None
        if len(parts) == 3:
            try:
                count = int(parts[2])
            except ValueError:
                raise InputError(f"parameter {name!r}: n in lo:hi:n must be a whole number, got {parts[2]!r}") \
                    from None
            if count < 1:
                raise InputError(f"parameter {name!r}: empty range (n = {count})")
        if high < low or (high == low and count not in (None, 1)):
            raise InputError(f"parameter {name!r}: empty range {spec!r} (hi must be above lo)")
        return Range(name, low=low, high=high, count=count)
    values = tuple(dict.fromkeys(_value(name, v.strip()) for v in spec.split(",") if v.strip()))
    if not values:
        raise InputError(f"parameter {name!r}: empty range")
    return Range(name, values=values)


def point_key(inputs: dict[str, Any], study: dict[str, Any]) -> str:
    """A point's identity: a hash of its inputs and of the ``study``'s (run length, base preset, DBC content,
    release: what else its row depends on), so the same key is the same row in any study. Keys of before the
    study's inputs were part of them match none: such rows cannot tell what they were computed with."""
    text = json.dumps({"point": {k: inputs[k] for k in INPUTS}, "study": study}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _complete(values: dict[str, Any], defaults: dict[str, Any] | None) -> dict[str, Any]:
    base = {name: p.default for name, p in PARAMETERS.items()} | (defaults or {})
    return {name: values.get(name, base[name]) for name in PARAMETERS}


def grid(ranges: list[Range], defaults: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Every combination of the ranges' values (the first range varies slowest); others from ``defaults``."""
    _distinct(ranges)
    names = [r.name for r in ranges]
    return [_complete(dict(zip(names, combo)), defaults) for combo in itertools.product(*(r.grid() for r in ranges))]


def sample(ranges: list[Range], samples: int, seed: int,
           defaults: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """``samples`` random points (numpy's PCG64 from ``seed``, parameters drawn in table order)."""
    import numpy as np

    _distinct(ranges)
    if samples < 1:
        raise InputError(f"--samples must be at least 1, got {samples}")
    rng = np.random.default_rng(seed)
    by_name = {r.name: r for r in ranges}
    order = [n for n in PARAMETERS if n in by_name]
    return [_complete({n: by_name[n].draw(rng) for n in order}, defaults) for _ in range(samples)]


def _distinct(ranges: list[Range]) -> None:
    names = [r.name for r in ranges]
    for name in names:
        if names.count(name) > 1:
            raise InputError(f"parameter {name!r} is given twice")
