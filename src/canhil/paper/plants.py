"""The experiment on a plant the design never saw: its tracking floors, its real-loop margins, its body figure.

* **Tracking floor.** The floor (:mod:`canhil.paper.floor`) is an optimal-control problem on the single-track
  model; none is solved on the 29 states of the multi-body model (its four tyres' combined-slip forces do not
  linearise into the floor's convex steps as one rear axle does). A plant's floor is the single-track floor of
  the same car: its mass, yaw inertia, centre of mass, track and linear axle cornering stiffnesses
  (:meth:`canhil.vehicle.mb_params.MbParams.single_track`). For the paper's car in MB form that is the paper's
  car itself, so the floor is the single-track plant's; what MB adds (roll, load transfer, compliance) is not
  in it, and an MB error below it would show that MB's roll, which raises its yaw gain by about 5 %, helps.
* **Real-loop margin.** :func:`canhil.paper.plant_margin.numeric_margin` on each plant, the single-track one too,
  so that both are measured by the same code.

An FMU plant has neither (:data:`NO_FMU`), so the paper does not run on one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from canhil.errors import InputError
from canhil.paper.experiment import ControllerSet
from canhil.paper.floor import Floor, tracking_floor
from canhil.paper.plant_margin import numeric_margin
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.mb_params import PAPER, mb_params
from canhil.vehicle.plants import ST, PlantSpec

FLOOR_DEFINITION = ("the single-track floor of the same car (mass, yaw inertia, centre of mass, track, linear axle "
                    "cornering stiffnesses); for the paper's car in MB form it is the single-track plant's floor")


NO_FMU = ("the paper's report needs each plant's real-loop margin, a linearisation of the plant's state, which an "
          "FMU does not expose, and its tracking floor, from the single-track car the plant stands for, which an FMU "
          "does not declare; run the manoeuvres on an FMU plant with canhil sim or canhil codesign")


def check_plant(plant: PlantSpec) -> None:
    """Refuse a plant the paper cannot judge (an FMU: :data:`NO_FMU`)."""
    if plant.kind == "fmu":
        raise InputError(f"plant {plant.text}: {NO_FMU}")


def folder_name(plant: PlantSpec) -> str:
    """Where a plant's figures go (the single-track plant's stay where they always were)."""
    return plant.text.replace(":", "-")


def plant_floors(plant: PlantSpec, reading: str, cset: ControllerSet, scenarios: dict[str, Manoeuvre],
                 st_floors: dict[tuple[str, str], Floor]) -> dict[tuple[str, str, str], Floor]:
    """(plant, reading, manoeuvre) → the floor of ``plant``'s car under ``reading`` (see the module docstring)."""
    out = {}
    for name, man in scenarios.items():
        if plant.vehicle_set == PAPER and (reading, name) in st_floors:
            out[(plant.text, reading, name)] = st_floors[(reading, name)]
        else:
            car = mb_params(plant.vehicle_set, man.params_for(cset.params)).single_track(cset.params)
            out[(plant.text, reading, name)] = tracking_floor(man, car)
    return out


def plant_margins(plant: PlantSpec, cset: ControllerSet, scenario: Manoeuvre) -> dict[str, Any]:
    """law → the numerical real-loop margin on ``plant`` and on the single-track plant, at the operating point
    of ``scenario`` (its speed and friction)."""
    params = scenario.params_for(cset.params)
    rows = {}
    for law, cf in cset.files.items():
        on_plant = numeric_margin(cf, plant, params)
        on_st = numeric_margin(cf, ST, params)
        eaten = on_st["loop_delay_margin_s"] - on_plant["loop_delay_margin_s"]
        rows[law] = {"plant": on_plant, "st": on_st, "eaten_s": eaten if np.isfinite(eaten) else None}
    return rows
