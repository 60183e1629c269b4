"""Deterministic virtual-time runs of a controller on a network, reduced to the numbers a design is judged by.

A run is :func:`canhil.ecu.runner.simulate` (the same loop as ``canhil sim``); the judgement reuses the run
measures of :mod:`canhil.paper.measures` (tracking, saturation) and the oscillation test of
:mod:`canhil.control.measures` (Fyf above 3 Hz after the steering).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from canhil.codesign.network import Network
from canhil.control.law import ControllerFile
from canhil.control.measures import oscillates
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.paper.measures import run_measures
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import ST, PlantSpec


@dataclass
class RunOutcome:
    scenario: str
    metrics: dict[str, Any]  # flat: one value per name (a table row's metric columns)
    series: dict[str, np.ndarray]


def run(net: Network, cf: ControllerFile, scenario: Manoeuvre, *, params: VehicleParams | None = None,
        duration_s: float | None = None, plant: PlantSpec = ST) -> RunOutcome:
    """One virtual-time run of ``cf`` on ``net`` through ``scenario``, on ``plant``."""
    vehicle = VehicleSpec(scenario=scenario, preset=net.preset, params=params or VehicleParams(), record=True,
                          duration_s=duration_s, sensor_period_s=net.sensor_period_s, plant=plant)
    controller = ControllerSpec(controller=cf, period_s=net.controller_period_s,
                                event_triggered=net.event_triggered)
    result = simulate(vehicle, controller, dbc=net.dbc_path)
    s = result.summary
    series = {k: np.asarray(v, dtype=float) for k, v in (result.series or {}).items()}
    resolution = net.contract.command.by_name["FyfDemand"].scale
    m = run_measures(series, s, resolution_n=resolution)
    delay = m.pop("loop_delay_s")
    m.pop("hf_window_s")
    hf = m["fyf_hf_rms_n"]
    m.update({
        "within_fyf_limit": bool(m["max_abs_fyf_n"] <= m["u_max_n"]),
        "oscillating": oscillates(hf, m["u_max_n"]),
        "saturated_fraction": s["saturated_fraction"],
        "loop_delay_count": delay["count"] or 0,
        "loop_delay_median_s": _num(delay["median_s"]),
        "loop_delay_max_s": _num(delay["max_s"]),
        "bus_load_mean": s["bus_load"]["mean"],
        "bus_load_peak": s["bus_load"]["peak"],
        "fallback_events": sum(s["fallback_events"].values()),
        "plant_event_t_s": s["plant_event"]["t_s"] if "plant_event" in s else None,
    })
    return RunOutcome(scenario.name, m, series)


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)
