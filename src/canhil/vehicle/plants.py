"""Which plant runs: the kinds, how one is named (``--plant``), and the one interface the vehicle ECU reads.

==============  ===========================================================================================
``st``          the nonlinear single-track plant the controllers were designed on (the default)
``mb``          the CommonRoad multi-body model, the paper's car in MB form (``mb:paper``)
``mb:NAME``     the multi-body model with a CommonRoad car as it is: ``ford-escort``, ``bmw-320i``,
                ``vw-vanagon`` (:mod:`canhil.vehicle.mb_params`)
``FILE.fmu``    an FMI 2.0 / 3.0 co-simulation FMU, its variables matched by name or by a mapping file
                (:mod:`canhil.vehicle.fmu_plant`)
==============  ===========================================================================================

Every plant offers :class:`VehiclePlant`; a new kind is one row of :data:`_MAKERS` and a class that offers it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from canhil.errors import InputError
from canhil.record import Frozen
from canhil.vehicle.fmu_plant import FmuPlant
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.mb_params import PAPER, SET_NAMES, mb_params
from canhil.vehicle.multibody import MultiBodyPlant, PlantEvent
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import Plant, PlantOutputs, TrackingStats

KINDS = ("st", "mb", "fmu")


class VehiclePlant(Protocol):
    """What the vehicle ECU reads and steers, whichever plant runs."""

    kind: str
    imposed_speed: bool  # True: the ECU imposes the scenario's speed (set_vx); False: the plant holds it itself
    extra_series: tuple[str, ...]  # outputs beyond PlantOutputs that a recorded run keeps (extra_values)
    variables: dict[str, dict[str, str]]  # an FMU's: its inputs' and outputs' roles → its variables (else empty)

    @property
    def vx(self) -> float: ...
    @property
    def t(self) -> float: ...
    @property
    def delta_cmd(self) -> float: ...
    @property
    def event(self) -> PlantEvent | None: ...
    def set_steer_command(self, delta_cmd: float) -> None: ...
    def set_vx(self, vx: float) -> None: ...  # called only where imposed_speed
    def advance_to(self, t: float) -> None: ...
    def advance_and_sample(self, t: float, r_ref: float, stats: TrackingStats) -> None: ...
    def tick_reference(self, params: VehicleParams) -> object: ...
    def run_ticks(self, t_ns: int, last_ns: int, tick_ns: int, segment_rows: tuple[tuple[float, ...], ...],
                  reference: object, stats: TrackingStats) -> int: ...
    def outputs(self) -> PlantOutputs: ...
    def extra_values(self) -> tuple[float, ...]: ...
    def close(self) -> None: ...  # at the end of the run: what the plant holds (an FMU instance) is freed


class PlantSpec(Frozen):
    """A plant by kind and, for ``mb``, its vehicle set; for ``fmu`` the FMU's path and its mapping file (or "")."""

    __slots__ = _fields = ("kind", "vehicle_set", "path", "mapping")
    kind: str
    vehicle_set: str
    path: str
    mapping: str

    def __init__(self, kind: str = "st", vehicle_set: str = "", path: str = "", mapping: str = "") -> None:
        self._assign(locals())
        if kind not in KINDS:
            raise InputError(f"unknown plant kind {kind!r} (known: st, mb, or a FILE.fmu)")
        if kind != "mb" and vehicle_set:
            raise InputError(f"the plant {kind} takes no vehicle set (only mb does)")
        if (kind == "fmu") != bool(path):
            raise InputError("an FMU plant is a path FILE.fmu" if kind == "fmu" else f"the plant {kind} is no file")
        if mapping and kind != "fmu":
            raise InputError(f"a plant mapping file is for an FMU plant (FILE.fmu), not for {kind}")
        if kind == "mb":
            if not vehicle_set:
                object.__setattr__(self, "vehicle_set", PAPER)
            elif vehicle_set not in SET_NAMES:
                raise InputError(f"unknown MB vehicle set {vehicle_set!r} (known: {', '.join(SET_NAMES)})")

    @property
    def text(self) -> str:
        """How ``--plant`` names it: ``st``, ``mb:paper``, ``mb:bmw-320i``, ``path/to/car.fmu``."""
        if self.kind == "fmu":
            return self.path
        return self.kind if not self.vehicle_set else f"{self.kind}:{self.vehicle_set}"

    @property
    def is_default(self) -> bool:
        return self.kind == "st"


ST = PlantSpec()


def parse_plant(text: str, mapping: str | None = None) -> PlantSpec:
    """``st``, ``mb``, ``mb:NAME`` or ``FILE.fmu`` (with ``mapping``, its mapping file)."""
    text = text.strip()
    if text.lower().endswith(".fmu"):
        return PlantSpec("fmu", path=text, mapping=str(mapping or ""))
    kind, _, vehicle_set = text.partition(":")
    if mapping:
        raise InputError(f"a plant mapping file is for an FMU plant (FILE.fmu), not for {text!r}")
    return PlantSpec(kind.strip(), vehicle_set.strip())


def _single_track(spec: PlantSpec, params: VehicleParams, scenario: Manoeuvre) -> Plant:
    return Plant(params, vx=scenario.speed(0.0))


def _multibody(spec: PlantSpec, params: VehicleParams, scenario: Manoeuvre) -> MultiBodyPlant:
    return MultiBodyPlant(params, mb_params(spec.vehicle_set, params), vx=scenario.speed(0.0), accel=scenario.accel)


def _fmu(spec: PlantSpec, params: VehicleParams, scenario: Manoeuvre) -> FmuPlant:
    return FmuPlant(spec.path, spec.mapping or None, params, scenario)


_MAKERS: dict[str, Callable[[PlantSpec, VehicleParams, Manoeuvre], VehiclePlant]] = {
    "st": _single_track, "mb": _multibody, "fmu": _fmu}


def make_plant(spec: PlantSpec, params: VehicleParams, scenario: Manoeuvre) -> VehiclePlant:
    """The plant ``spec`` names, for ``scenario`` with ``params`` (the scenario's μ already applied)."""
    return _MAKERS[spec.kind](spec, params, scenario)
