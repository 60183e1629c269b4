"""Deterministic virtual-time runs of a controller on a network, reduced to the numbers a design is judged by,
and the one verdict on a design and its runs (:func:`verdict`: what ``codesign`` and ``sweep`` both report).

A run is :func:`canhil.ecu.runner.simulate` (the same loop as ``canhil sim``); the judgement reuses the run
measures of :mod:`canhil.paper.measures` (tracking, saturation) and the oscillation test of
:mod:`canhil.control.measures` (Fyf above 3 Hz after the steering). The controller is told the network's sensor
period, so that its staleness limit follows it (as ``canhil sim`` does with the DBC's period), and the vehicle's
command timeout follows the period the commands come at (:mod:`canhil.ecu.timeouts`).

A run only counts for a design when the loop closed in it (:func:`loop_faults`): commands were applied and loop
delays measured, nothing fell back, and the controller ended applying its commands. A controller that never left
INIT leaves the driver steering alone: its runs track badly but stay "within every bound", as no command was sent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from canhil.codec.messages import CtrlStatus
from canhil.codesign.network import Network, loop_delay, loop_period
from canhil.control.law import ControllerFile
from canhil.control.measures import oscillates
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.ecu.timeouts import command_timeout_ns, data_timeout_ns
from canhil.paper.measures import demand_resolution, run_measures
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import ST, PlantSpec

MEASURED_SLACK_S = 1e-6  # measured delays carry µs timestamps
CERTIFIED, INFEASIBLE, NOT_CLOSED, BOUND_VIOLATED = "certified", "infeasible", "loop not closed", "bound violated"


@dataclass
class RunOutcome:
    scenario: str
    metrics: dict[str, Any]  # flat: one value per name (a table row's metric columns)
    series: dict[str, np.ndarray]

    @property
    def faults(self) -> list[str]:
        return loop_faults(self.metrics)

    def within(self, bound_s: float) -> bool:
        return bound_held(self.metrics, bound_s)


class Timeouts(NamedTuple):
    data_s: float  # the controller's limit on its sensor data
    command_s: float  # the vehicle's limit on the commands


def timeouts(net: Network) -> Timeouts:
    """The ECUs' reception timeouts in runs on ``net``: a few periods of the frames they wait for."""
    b = loop_delay(net).budget
    return Timeouts(data_timeout_ns(round(b.sensor_period_s * 1e9)) / 1e9,
                    command_timeout_ns(round(loop_period(b) * 1e9)) / 1e9)


def loop_faults(m: dict[str, Any]) -> list[str]:
    """Why the loop did not close in a run with metrics ``m`` (empty: it closed)."""
    out = []
    if not m["commands_applied"]:
        out.append("no command was applied")
    if not m["loop_delay_count"]:
        out.append("no loop delay was measured")
    if not CtrlStatus[m["controller_status"]].applied:
        out.append(f"the controller ended in {m['controller_status']}")
    if m["fallback_events"]:
        out.append(f"{m['fallback_events']} fallback events")
    return out


def bound_held(m: dict[str, Any], bound_s: float) -> bool:
    """Did the measured loop delays stay within ``bound_s``? False when none was measured: nothing held."""
    return bool(m["loop_delay_count"]) and m["loop_delay_max_s"] <= bound_s + MEASURED_SLACK_S


def verdict(judged_ok: bool, runs: Sequence[RunOutcome], bound_s: float) -> str:
    """The one verdict on a design and its runs: certified only when the gain covers the worst case
    (``judged_ok``), the loop closed in every run and every measured loop delay stayed within the bound."""
    if not judged_ok:
        return INFEASIBLE
    if any(r.faults for r in runs):
        return NOT_CLOSED
    if not all(r.within(bound_s) for r in runs):
        return BOUND_VIOLATED
    return CERTIFIED


def run(net: Network, cf: ControllerFile, scenario: Manoeuvre, *, params: VehicleParams | None = None,
        duration_s: float | None = None, plant: PlantSpec = ST) -> RunOutcome:
    """One virtual-time run of ``cf`` on ``net`` through ``scenario``, on ``plant``."""
    vehicle = VehicleSpec(scenario=scenario, preset=net.preset, params=params or VehicleParams(), record=True,
                          duration_s=duration_s, sensor_period_s=net.sensor_period_s,
                          command_timeout_s=timeouts(net).command_s, plant=plant)
    controller = ControllerSpec(controller=cf, period_s=net.controller_period_s,
                                event_triggered=net.event_triggered, sensor_period_s=net.sensor_period_s)
    result = simulate(vehicle, controller, dbc=net.dbc_path, network=net.contract.roles)
    s = result.summary
    series = {k: np.asarray(v, dtype=float) for k, v in (result.series or {}).items()}
    m = run_measures(series, s, resolution_n=demand_resolution(net.contract))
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
        "commands_applied": s["commands_applied"],
        "controller_status": s["controller"]["status"],
        "data_timeout_s": s["controller"]["data_timeout_s"],
    })
    faults = loop_faults(m)
    m.update({"loop_closed": not faults, "loop_faults": "; ".join(faults)})
    return RunOutcome(scenario.name, m, series)


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)
