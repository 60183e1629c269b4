"""The runtime control law and its controller file: everything a controller ECU needs, and nothing heavy.

This module must not import numpy-heavy design code, cvxpy or scipy: the controller ECU process imports it at
start-up. A controller file is JSON; its required fields and their meaning:

* ``law`` — one of :data:`LAWS`; ``state`` — always ``["vy", "r_err", "int_r_err"]``;
* ``K`` — three gains in SI units (N per m/s, N per rad/s, N per rad), sign convention Fyf = K·ξ with
  ξ = [vy, r − r_ref, ∫(r − r_ref)]; the vy gain is 0 for the output-feedback laws;
* ``needs_vy``, ``u_max`` (N, the |Fyf| clamp), ``tau_max`` (s, the delay bound of the design);
* ``gamma``, ``rho``, ``kappa``, ``solver`` (null for LQR), ``certificate`` (null for LQR);
* ``verification`` with at least ``delay_margin_s``; ``inner`` (the force loop, see
  :mod:`canhil.control.inner`); ``vehicle`` (every model parameter the design used).

Anti-windup (``anti_windup``): "clamp" stops the integral while the demand is saturated and the error would
drive it further into saturation (conditional integration). The reference of a hard manoeuvre on low friction
cannot be tracked, and a free integrator then winds up and overshoots long after the steering has ended; the
clamp only acts while |K·ξ| > u_max, i.e. outside the region the design certifies. "none" is the plain law.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, NamedTuple

from canhil.control.inner import validate_inner
from canhil.errors import InputError, ParseError
from canhil.files import read_json, write_text
from canhil.record import Frozen

LAWS: tuple[str, ...] = ("hinf", "lqr", "lqr-paper", "hinf-tracking")
STATE: tuple[str, ...] = ("vy", "r_err", "int_r_err")
ANTI_WINDUP = ("clamp", "none")
FORMAT = "canhil-controller/1"


class ControllerFile(Frozen):
    """A controller file's content, validated. ``raw`` keeps the whole JSON object (design details too)."""

    __slots__ = _fields = ("law", "K", "u_max", "tau_max", "gamma", "rho", "kappa", "solver", "needs_vy", "inner",
                           "vehicle", "certificate", "verification", "anti_windup", "raw")
    _not_compared = ("raw",)
    law: str
    K: tuple[float, float, float]
    u_max: float
    tau_max: float
    gamma: float | None
    rho: float | None
    kappa: float | None
    solver: str | None
    needs_vy: bool
    inner: dict[str, Any]
    vehicle: dict[str, Any]
    certificate: dict[str, Any] | None
    verification: dict[str, Any]
    anti_windup: str
    raw: dict[str, Any]

    def __init__(self, law: str, K: tuple[float, float, float], u_max: float, tau_max: float, gamma: float | None,
                 rho: float | None, kappa: float | None, solver: str | None, needs_vy: bool, inner: dict[str, Any],
                 vehicle: dict[str, Any], certificate: dict[str, Any] | None, verification: dict[str, Any],
                 anti_windup: str = "clamp", raw: dict[str, Any] | None = None) -> None:
        if raw is None:
            raw = {}
        self._assign(locals())

    @property
    def delay_margin_s(self) -> float:
        """The verified delay margin (s); null in the file means no gain crossover (infinite)."""
        value = self.verification["delay_margin_s"]
        return math.inf if value is None else float(value)

    def to_dict(self) -> dict[str, Any]:
        """The JSON object: the validated fields first, then the rest of ``raw`` (design details)."""
        out: dict[str, Any] = {
            "format": FORMAT, "law": self.law, "state": list(STATE), "K": list(self.K),
            "needs_vy": self.needs_vy, "u_max": self.u_max, "tau_max": self.tau_max, "gamma": self.gamma,
            "rho": self.rho, "kappa": self.kappa, "solver": self.solver, "anti_windup": self.anti_windup,
            "inner": self.inner, "verification": self.verification, "certificate": self.certificate,
            "vehicle": self.vehicle,
        }
        return {**out, **{k: v for k, v in self.raw.items() if k not in out}}


def _number(data: dict[str, Any], name: str, *, positive: bool = False,
            optional: bool = False) -> float | None:
    value = data.get(name)
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"field {name!r} must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise InputError(f"field {name!r} must be positive, got {value!r}")
    return float(value)


def _is_finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _dict(data: dict[str, Any], name: str, *, optional: bool = False) -> dict[str, Any] | None:
    value = data.get(name)
    if value is None and optional:
        return None
    if not isinstance(value, dict):
        raise InputError(f"field {name!r} must be an object, got {type(value).__name__}")
    return value


def controller_from_dict(data: Any) -> ControllerFile:
    """Validate a controller object; InputError names the first missing or invalid field."""
    if not isinstance(data, dict):
        raise InputError("a controller file must hold a JSON object")
    missing = [k for k in ("law", "state", "K", "needs_vy", "u_max", "tau_max", "verification", "inner",
                           "vehicle") if k not in data]
    if missing:
        raise InputError(f"missing field(s): {', '.join(missing)}")
    if data.get("format", FORMAT) != FORMAT:
        raise InputError(f"field 'format': unknown format {data['format']!r} (this canhil reads {FORMAT!r})")
    law = data["law"]
    if law not in LAWS:
        raise InputError(f"field 'law': unknown law {law!r} (known: {', '.join(LAWS)})")
    if data["state"] != list(STATE):
        raise InputError(f"field 'state' must be {list(STATE)}, got {data['state']!r}")
    K = data["K"]
    if not isinstance(K, list) or len(K) != 3 or not all(_is_finite_number(k) for k in K):
        raise InputError(f"field 'K' must be three finite numbers, got {K!r}")
    needs_vy = data["needs_vy"]
    if not isinstance(needs_vy, bool):
        raise InputError(f"field 'needs_vy' must be true or false, got {needs_vy!r}")
    if not needs_vy and K[0] != 0:
        raise InputError("field 'K': the vy gain must be 0 when 'needs_vy' is false")
    solver = data.get("solver")
    if solver is not None and not isinstance(solver, str):
        raise InputError(f"field 'solver' must be a string or null, got {solver!r}")
    anti_windup = data.get("anti_windup", "clamp")
    if anti_windup not in ANTI_WINDUP:
        raise InputError(f"field 'anti_windup' must be one of {', '.join(ANTI_WINDUP)}, got {anti_windup!r}")
    verification = _dict(data, "verification")
    if "delay_margin_s" not in verification:
        raise InputError("field 'verification' lacks 'delay_margin_s'")
    margin = verification["delay_margin_s"]
    if margin is not None and not (isinstance(margin, (int, float)) and not isinstance(margin, bool)
                                   and math.isfinite(margin) and margin >= 0):
        raise InputError(f"field 'verification.delay_margin_s' must be a non-negative number, got {margin!r}")
    vehicle = _dict(data, "vehicle")
    if not vehicle:
        raise InputError("field 'vehicle' must list the model parameters the design used")
    try:
        inner = validate_inner(_dict(data, "inner"))
    except InputError as exc:
        raise InputError(f"field 'inner': {exc}") from None
    return ControllerFile(
        law=law, K=(float(K[0]), float(K[1]), float(K[2])), u_max=_number(data, "u_max", positive=True),
        tau_max=_number(data, "tau_max", positive=True),
        gamma=_number(data, "gamma", positive=True, optional=True),
        rho=_number(data, "rho", positive=True, optional=True),
        kappa=_number(data, "kappa", positive=True, optional=True), solver=solver, needs_vy=needs_vy,
        inner=inner, vehicle=vehicle, certificate=_dict(data, "certificate", optional=True),
        verification=verification, anti_windup=anti_windup, raw=data,
    )


def load_controller(path: str | Path) -> ControllerFile:
    """Read and validate a controller file; ParseError names the file and the field."""
    path = Path(path)
    data = read_json(path, "controller file")
    try:
        return controller_from_dict(data)
    except InputError as exc:
        raise ParseError(str(exc), path=path) from None


def save_controller(cf: ControllerFile, path: str | Path) -> None:
    """Write the controller as indented JSON (written to a temporary name, then renamed into place)."""
    write_text(path, json.dumps(cf.to_dict(), indent=2) + "\n", "controller file")


def default_controller_path(law: str) -> Path:
    """The packaged controller file of ``law`` (shipped so that a run needs no solver)."""
    if law not in LAWS:
        raise InputError(f"unknown law {law!r} (known: {', '.join(LAWS)})")
    # next to this package, not through importlib.resources (its readers import zipfile, for zipped installs)
    return Path(__file__).parents[1] / "controllers" / f"{law}.json"


class LawStep(NamedTuple):
    """One step of the law: the demand it sends (clamped), the demand before the clamp, and whether it clamped."""

    fyf_demand: float  # N, clamped to ±u_max
    fyf_unclamped: float  # N, K·ξ
    saturated: bool


class PiLaw:
    """Fyf = sat(K·ξ) at the task period: ξ = [vy, r − r_ref, ∫(r − r_ref)], the integral by forward sums."""

    def __init__(self, cf: ControllerFile) -> None:
        self.cf = cf
        self.k_vy, self.k_r, self.k_int = cf.K
        self.u_max = cf.u_max
        self.clamp = cf.anti_windup == "clamp"
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def update(self, r: float, r_ref: float, vy: float | None, dt: float) -> LawStep:
        """One period: integrate the yaw-rate error over ``dt``, then Fyf = clamp(K·ξ, ±u_max)."""
        for name, value in (("r", r), ("r_ref", r_ref), ("dt", dt)):
            if not _is_finite_number(value):
                raise InputError(f"{name} must be a finite number, got {value!r}")
        if not dt > 0:
            raise InputError(f"dt must be positive, got {dt!r}")
        if vy is None:
            if self.cf.needs_vy:
                raise InputError(f"law {self.cf.law!r} needs the lateral velocity vy (full-state feedback)")
            vy = 0.0
        elif not _is_finite_number(vy):
            raise InputError(f"vy must be a finite number, got {vy!r}")
        error = r - r_ref
        base = self.k_vy * vy + self.k_r * error
        held = base + self.k_int * self.integral
        if not self.clamp or abs(held) < self.u_max or self.k_int * error * held < 0:
            self.integral += error * dt  # conditional integration: held while saturated and winding further
        u = base + self.k_int * self.integral
        demand = min(self.u_max, max(-self.u_max, u))
        return LawStep(fyf_demand=demand, fyf_unclamped=u, saturated=demand != u)
