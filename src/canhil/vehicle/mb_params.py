"""Parameter sets of the CommonRoad multi-body model (MB): the library's cars as they are, and the paper's car.

The model and its sets come from ``commonroad-vehicle-models`` (import ``vehiclemodels``; Althoff, M. and
Würsching, G., "CommonRoad: Vehicle Models", TU Munich, 2020). Its sets 1-3 have every MB parameter: a Ford
Escort, a BMW 320i and a VW Vanagon (set 4, a truck, has none). They are read with the library's own loader and
kept in canhil's on-disk cache (the loader's configuration library takes a fifth of a second to import).

``paper`` is the paper's car (Wang et al. 2016, Table 1) in MB form. From the paper: mass m, yaw inertia I_z,
the axle distances lf and lr from the car's centre of mass, and the track T_f = T_r = 2 x the half track. The
unsprung masses are the BMW's and the sprung mass is the rest (m_s = m - m_uf - m_ur). MB measures a and b from
the sprung mass's centre, and its unsprung masses sit on the axles, so a = (m·lf - m_ur·l)/m_s and b = l - a put
the whole car's centre where the paper's is: the static axle loads are the paper's m·g·lr/l and m·g·lf/l (with
a = lf the unsprung masses would move it 4 mm back, and the car would understeer 1.4 % less at 30 m/s).

The tyres are the BMW's PAC2002 set with two changes. Per axle, the cornering stiffness factor p_ky1 is scaled
so that the axle's linear cornering stiffness (p_ky1 x the axle's static load: the slope at straight running,
where the camber is zero) equals the paper's Cf and Cr0. On both axles, the offsets p_hy1 (slip) and p_vy1
(force) are 0: the library multiplies these constant offsets of PAC2002 by the sign of the camber, so that they
mirror between the left and right wheels; but at straight running the camber is zero and they switch with the
body's roll, a relay of ±p_vy1·Fz (about ±40 N per tyre on μ = 0.3) that makes the car wander with no steering
and dominates a gentle manoeuvre. The paper's car is symmetric and has no such offsets; the camber terms p_hy3
and p_vy3, continuous in the camber, stay. The CommonRoad sets keep the offsets as they are.

Everything else (roll and pitch inertias, springs, dampers, roll axis, tyre radius and vertical stiffness, the
torque split, the longitudinal limits) is the BMW 320i's as it is.

Every set, on the road of a scenario: the scenario's friction μ scales the tyre's friction as PAC2002's friction
scaling factor λ_μ = μ / p_dy1 does (p_dx1, p_dy1 and the vertical shifts p_vx1, p_vy1, p_vy3, which PAC2002
multiplies by λ_μ as well), so the peak lateral friction at zero camber is μ. The steering limits: canhil's
actuator stays in front of the plant and the library constrains the steering rate and angle too, so the two
combine to the smaller rate and the smaller angle; the paper's car takes the actuator's own limits.
"""

from __future__ import annotations

import importlib.util
import math
import os
from typing import Any

from canhil._core import MB_PARAMETERS
from canhil.cache import cached
from canhil.errors import InputError
from canhil.vehicle.params import G, VehicleParams

PAPER = "paper"
LIBRARY_SETS: dict[str, int] = {"ford-escort": 1, "bmw-320i": 2, "vw-vanagon": 3}  # name → the library's vehicle id
SET_NAMES = (PAPER, *LIBRARY_SETS)
BASE_OF_PAPER = "bmw-320i"

GROUPS = ("body", "steering", "longitudinal", "front", "rear")  # the compiled model's parameters, by group
FRICTION_SCALED = ("p_dx1", "p_dy1", "p_vx1", "p_vy1", "p_vy3")  # multiplied by λ_μ (see the module docstring)
SIGN_OFFSETS = ("p_hy1", "p_vy1")  # the offsets the library switches with the camber's sign: 0 on the paper's car


def _group_fields() -> dict[str, tuple[str, ...]]:
    out: dict[str, list[str]] = {g: [] for g in GROUPS}
    for name in MB_PARAMETERS:
        group, field = name.split(".")
        out[group].append(field)
    return {g: tuple(v) for g, v in out.items()}


FIELDS = _group_fields()


def _library_files(vehicle_id: int) -> tuple[str, str]:
    spec = importlib.util.find_spec("vehiclemodels")
    if spec is None or not spec.submodule_search_locations:
        raise InputError("the MB plant needs the package commonroad-vehicle-models (pip install "
                         "commonroad-vehicle-models)")
    folder = os.path.join(list(spec.submodule_search_locations)[0], "parameters")
    return os.path.join(folder, f"parameters_vehicle{vehicle_id}.yaml"), os.path.join(folder, "parameters_tire.yaml")


def _load_library_set(vehicle_id: int) -> dict[str, dict[str, float]]:
    """The set as the library's loader gives it, as plain numbers by group (the tyre as both axles')."""
    from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

    p = setup_vehicle_parameters(vehicle_id=vehicle_id)
    sources = {"body": p, "steering": p.steering, "longitudinal": p.longitudinal, "front": p.tire, "rear": p.tire}
    out = {}
    for group, fields in FIELDS.items():
        values = {f: getattr(sources[group], f) for f in fields}
        missing = sorted(f for f, v in values.items() if v is None)
        if missing:
            raise InputError(f"CommonRoad vehicle set {vehicle_id} has no value for {', '.join(missing)}")
        out[group] = {f: float(v) for f, v in values.items()}
    return out


def library_set(name: str) -> dict[str, dict[str, float]]:
    """The library's set ``name`` as it is (cached by its files' size and time, as Python caches bytecode)."""
    vehicle_id = LIBRARY_SETS[name]
    stamps = []
    for path in _library_files(vehicle_id):
        try:
            st = os.stat(path)
        except OSError as exc:
            raise InputError(f"CommonRoad vehicle set {name!r}: cannot read {path}: {exc.strerror}") from None
        stamps.append((os.path.basename(path), st.st_size, st.st_mtime_ns))
    return cached("mb-vehicle-set", (vehicle_id, tuple(stamps)), lambda: _load_library_set(vehicle_id))


def static_axle_loads(body: dict[str, float]) -> tuple[float, float]:
    """(front, rear) static axle loads, N, as the library's ``init_mb`` sets them up."""
    l = body["a"] + body["b"]
    return (body["m_s"] * G * body["b"] / l + body["m_uf"] * G, body["m_s"] * G * body["a"] / l + body["m_ur"] * G)


class MbParams:
    """One MB parameter set on one road, ready for the compiled model: numbers by group (see :data:`FIELDS`)."""

    __slots__ = ("name", "mu", "groups")

    def __init__(self, name: str, mu: float, groups: dict[str, dict[str, float]]) -> None:
        self.name, self.mu, self.groups = name, mu, groups
        for group, fields in FIELDS.items():
            for field in fields:
                value = groups[group][field]
                if not (isinstance(value, float) and math.isfinite(value)):
                    raise InputError(f"MB parameter {group}.{field} of set {name!r} must be a finite number, "
                                     f"got {value!r}")

    def core_row(self) -> tuple[float, ...]:
        """The parameters in the compiled model's order (``canhil._core.MB_PARAMETERS``)."""
        return tuple(self.groups[g][f] for g, f in (n.split(".") for n in MB_PARAMETERS))

    @property
    def body(self) -> dict[str, float]:
        return self.groups["body"]

    def cornering_stiffness(self) -> tuple[float, float]:
        """(front, rear) linear axle cornering stiffness at the static loads, N/rad (|p_ky1| x axle load)."""
        fz_f, fz_r = static_axle_loads(self.body)
        return abs(self.groups["front"]["p_ky1"]) * fz_f, abs(self.groups["rear"]["p_ky1"]) * fz_r

    def single_track(self, base: VehicleParams) -> VehicleParams:
        """The single-track car with this set's mass, yaw inertia, axle distances and linear cornering stiffnesses
        (the other fields, the actuator and the reference's kus among them, are ``base``'s)."""
        cf, cr = self.cornering_stiffness()
        b = self.body
        l = b["a"] + b["b"]
        lf = (b["m_s"] * b["a"] + b["m_ur"] * l) / b["m"]  # the whole car's centre: the unsprung masses on the axles
        return base.replace(m=b["m"], iz=b["I_z"], lf=lf, lr=l - lf, half_track=0.5 * b["T_f"], cf=cf, cr0=cr,
                            mu=self.mu)

    def to_dict(self) -> dict[str, Any]:
        return {"set": self.name, "mu": self.mu, **{g: dict(v) for g, v in self.groups.items()}}


def _paper_groups(vehicle: VehicleParams) -> dict[str, dict[str, float]]:
    base = library_set(BASE_OF_PAPER)
    body = dict(base["body"])
    m_s = vehicle.m - body["m_uf"] - body["m_ur"]
    if not m_s > 0:
        raise InputError(f"the paper's car in MB form: mass {vehicle.m!r} kg leaves no sprung mass")
    a = (vehicle.m * vehicle.lf - body["m_ur"] * vehicle.l) / m_s  # the whole car's centre of mass at lf
    body.update(m=vehicle.m, m_s=m_s, I_z=vehicle.iz, a=a, b=vehicle.l - a, T_f=2.0 * vehicle.half_track,
                T_r=2.0 * vehicle.half_track)
    fz_f, fz_r = static_axle_loads(body)
    front, rear = dict(base["front"]), dict(base["rear"])
    front["p_ky1"] = -vehicle.cf / fz_f  # negative: the library's slip angle has the opposite sign of canhil's
    rear["p_ky1"] = -vehicle.cr0 / fz_r
    for tyre in (front, rear):
        tyre.update(dict.fromkeys(SIGN_OFFSETS, 0.0))
    steering = {"min": -vehicle.steer_max, "max": vehicle.steer_max, "v_min": -vehicle.steer_rate_max,
                "v_max": vehicle.steer_rate_max}
    return {"body": body, "steering": steering, "longitudinal": dict(base["longitudinal"]), "front": front,
            "rear": rear}


def mb_params(name: str, vehicle: VehicleParams) -> MbParams:
    """Set ``name`` on the road of ``vehicle`` (its μ; for ``paper`` also its mass, inertia, geometry, stiffnesses
    and actuator). An unknown name is a one-line error listing the known ones."""
    if name == PAPER:
        groups = _paper_groups(vehicle)
    elif name in LIBRARY_SETS:
        groups = {g: dict(v) for g, v in library_set(name).items()}
    else:
        raise InputError(f"unknown MB vehicle set {name!r} (known: {', '.join(SET_NAMES)})")
    scale = vehicle.mu / groups["front"]["p_dy1"]  # PAC2002's λ_μ: the road's friction
    for axle in ("front", "rear"):
        for field in FRICTION_SCALED:
            groups[axle][field] *= scale
    return MbParams(name, vehicle.mu, groups)
