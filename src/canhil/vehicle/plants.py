"""Which plant runs: the kinds, how one is named (``--plant``), and the one interface the vehicle ECU reads.

==============  ===========================================================================================
``st``          the nonlinear single-track plant the controllers were designed on (the default)
``mb``          the CommonRoad multi-body model, the paper's car in MB form (``mb:paper``)
``mb:NAME``     the multi-body model with a CommonRoad car as it is: ``ford-escort``, ``bmw-320i``,
                ``vw-vanagon`` (:mod:`canhil.vehicle.mb_params`)
``FILE.fmu``    a co-simulation FMU: named here, not built yet (the shared FMU adapter will serve it)
==============  ===========================================================================================

Every plant offers :class:`VehiclePlant`; a new kind is one row of :data:`_MAKERS` and a class that offers it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from canhil.errors import InputError, NotBuiltError
from canhil.record import Frozen
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.mb_params import PAPER, SET_NAMES, mb_params
from canhil.vehicle.multibody import MultiBodyPlant, PlantEvent
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import Plant, PlantOutputs, TrackingStats

KINDS = ("st", "mb")
FMU_NOT_BUILT = "FMU plants are not built yet: --plant takes st or mb[:SET] for now"


class VehiclePlant(Protocol):
    """What the vehicle ECU reads and steers, whichever plant runs."""

    kind: str
    imposed_speed: bool  # True: the ECU imposes the scenario's speed (set_vx); False: the plant holds it itself
    extra_series: tuple[str, ...]  # outputs beyond PlantOutputs that a recorded run keeps (extra_values)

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


class PlantSpec(Frozen):
    """A plant by kind and, for ``mb``, its vehicle set (``st`` has none)."""

    __slots__ = _fields = ("kind", "vehicle_set")
    kind: str
    vehicle_set: str

    def __init__(self, kind: str = "st", vehicle_set: str = "") -> None:
        self._assign(locals())
        if kind not in KINDS:
            raise InputError(f"unknown plant kind {kind!r} (known: {', '.join(KINDS)}, or a FILE.fmu)")
        if kind == "st" and vehicle_set:
            raise InputError("the single-track plant st takes no vehicle set (its vehicle is the paper's)")
        if kind == "mb":
            if not vehicle_set:
                object.__setattr__(self, "vehicle_set", PAPER)
            elif vehicle_set not in SET_NAMES:
                raise InputError(f"unknown MB vehicle set {vehicle_set!r} (known: {', '.join(SET_NAMES)})")

    @property
    def text(self) -> str:
        """How ``--plant`` names it: ``st``, ``mb:paper``, ``mb:bmw-320i``."""
        return self.kind if not self.vehicle_set else f"{self.kind}:{self.vehicle_set}"

    @property
    def is_default(self) -> bool:
        return self.kind == "st"


ST = PlantSpec()


def parse_plant(text: str) -> PlantSpec:
    """``st``, ``mb``, ``mb:NAME``; ``FILE.fmu`` is named but not built (:class:`NotBuiltError`)."""
    text = text.strip()
    if text.lower().endswith(".fmu"):
        raise NotBuiltError(f"--plant {text}: {FMU_NOT_BUILT}")
    kind, _, vehicle_set = text.partition(":")
    return PlantSpec(kind.strip(), vehicle_set.strip())


def _single_track(spec: PlantSpec, params: VehicleParams, scenario: Manoeuvre) -> Plant:
    return Plant(params, vx=scenario.speed(0.0))


def _multibody(spec: PlantSpec, params: VehicleParams, scenario: Manoeuvre) -> MultiBodyPlant:
    return MultiBodyPlant(params, mb_params(spec.vehicle_set, params), vx=scenario.speed(0.0), accel=scenario.accel)


_MAKERS: dict[str, Callable[[PlantSpec, VehicleParams, Manoeuvre], VehiclePlant]] = {
    "st": _single_track, "mb": _multibody}


def make_plant(spec: PlantSpec, params: VehicleParams, scenario: Manoeuvre) -> VehiclePlant:
    """The plant ``spec`` names, for ``scenario`` with ``params`` (the scenario's μ already applied)."""
    return _MAKERS[spec.kind](spec, params, scenario)
