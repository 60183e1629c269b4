"""The study's tasks: pure functions of their inputs (plain values in, a plain row out), so that Dask may run
them anywhere, re-run them when a worker is lost, and a finished row can stand for its task.

A task never raises for a bad point: the row records the error, and the study goes on.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Any

from canhil.bus.presets import BusPreset
from canhil.codec.messages import Contract
from canhil.codec.network import open_network
from canhil.codesign.design import check_loop, synthesise
from canhil.codesign.network import Network, loop_delay, loop_period
from canhil.codesign.runs import CERTIFIED, run, verdict
from canhil.control.law import ControllerFile, controller_from_dict, default_controller_path, load_controller
from canhil.errors import CanhilError, FileAccessError
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import parse_plant

METRICS = (
    "worst_loop_delay_s", "worst_with_hold_s", "sensor_wcrt_s", "command_wcrt_s", "utilization", "controller_tau_s",
    "delay_margin_s", "real_loop_margin_s", "real_loop_required_s", "design_covers", "afi_margin_covers",
    "certified", "loop_closed", "loop_faults", "commands_applied", "controller_status", "data_timeout_s",
    "rms_yaw_error_deg_s", "peak_yaw_error_deg_s", "peak_yaw_ref_deg_s", "max_abs_vy_m_s", "max_abs_ay_m_s2",
    "max_abs_fyf_n", "u_max_n", "time_at_saturation_s", "saturated_fraction", "fyf_hf_rms_n", "fyf_hf_peak_hz",
    "within_fyf_limit", "oscillating", "loop_delay_count", "loop_delay_median_s", "loop_delay_max_s",
    "bus_load_mean", "bus_load_peak", "fallback_events", "plant_event_t_s",
)


def design_task(law: str, tau_s: float) -> dict[str, Any]:
    """A controller file (as a dict) for ``law`` at ``tau_s``, or the reason there is none."""
    try:
        return {"controller": synthesise(law, tau_s, VehicleParams()).to_dict(), "error": ""}
    except CanhilError as exc:
        return {"controller": None, "error": f"{type(exc).__name__}: {exc}"}


# Worker-side caches, keyed by everything the value depends on: a worker runs many points on the same DBC and
# laws, and parsing the DBC or a controller file again for each would cost more than the study machinery.
@functools.lru_cache(maxsize=8)
def _database(dbc: str, network: str | None, mtimes_ns: tuple[int, ...]) -> tuple[Any, Contract]:
    return open_network(network, dbc, cantools=True)


@functools.lru_cache(maxsize=16)
def _packaged(law: str) -> ControllerFile:
    return load_controller(default_controller_path(law))


def _controller(inputs: dict[str, Any], design: dict[str, Any] | None) -> ControllerFile:
    if inputs["tau_s"] is None:
        return _packaged(inputs["law"])
    if design is None or design["controller"] is None:
        raise _PointError("design: " + (design or {}).get("error", "no design"))
    return controller_from_dict(design["controller"])


class _PointError(Exception):
    pass


def _network(inputs: dict[str, Any], base: dict[str, Any], dbc: str, network: str | None) -> Network:
    preset = BusPreset(**{**base, "bitrate": inputs["bitrate"], "phasing": inputs["phasing"], "seed": inputs["seed"],
                          "load_scale": inputs["load_scale"]})
    try:
        mtimes = tuple(os.stat(path).st_mtime_ns for path in (dbc, network) if path is not None)
    except OSError as exc:
        raise FileAccessError(f"cannot read {exc.filename}: {exc.strerror or exc}") from None
    db, contract = _database(dbc, network, mtimes)
    return Network(db, contract, Path(dbc), preset, sensor_period_s=inputs["sensor_period_s"],
                   controller_period_s=inputs["controller_period_s"])


def _params(lam: float) -> VehicleParams:
    """The plant's rear stiffness at λ (the front stiffness and the reference stay the nominal car's)."""
    p = VehicleParams()
    return p.replace(cr0=p.cr0 * (1 + p.cr_uncertainty * lam), cf=p.cf)


def run_task(inputs: dict[str, Any], design: dict[str, Any] | None, base: dict[str, Any], dbc: str,
             duration_s: float | None, network: str | None = None) -> dict[str, Any]:
    """One point: analysis of its bus, one virtual-time run, the metrics (or the error) as a flat row.
    ``network``: the network map's file (None: the packaged map), on ``dbc``."""
    row: dict[str, Any] = {name: math.nan for name in METRICS}
    try:
        cf = _controller(inputs, design)
        net = _network(inputs, base, dbc, network)
        delay = loop_delay(net)
        scenario = get_manoeuvre(inputs["manoeuvre"]).replace(mu=inputs["mu"], vx=inputs["vx"])
        outcome = run(net, cf, scenario, params=_params(inputs["lam"]), duration_s=duration_s,
                      plant=parse_plant(inputs["plant"]))
        worst = delay.with_hold_s
        row.update({"worst_loop_delay_s": delay.bound_s, "worst_with_hold_s": worst,
                    "sensor_wcrt_s": delay.budget.sensor_wcrt_s, "command_wcrt_s": delay.budget.command_wcrt_s,
                    "utilization": delay.budget.utilization, "controller_tau_s": cf.tau_max,
                    "delay_margin_s": cf.delay_margin_s, "design_covers": bool(cf.tau_max >= worst)})
        covered = False
        if delay.bounded:  # judged as codesign and canhil sim judge it: on the loop that runs
            check = check_loop(cf, period_s=loop_period(delay.budget), loop_delay_s=delay.bound_s,
                               with_hold_s=worst)
            covered = check.ok
            row.update({"real_loop_margin_s": check.real_margin_s, "real_loop_required_s": check.real_required_s,
                        "afi_margin_covers": check.afi_ok})
        else:
            row.update({"afi_margin_covers": False})
        row["certified"] = verdict(covered, [outcome], delay.bound_s) == CERTIFIED  # codesign's verdict
        row.update({k: outcome.metrics[k] for k in METRICS if k in outcome.metrics})
        row = {k: (math.nan if v is None else v) for k, v in row.items()}
        row["error"] = ""
    except _PointError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # noqa: BLE001 - a study records every failing point and goes on
        row["error"] = f"{type(exc).__name__}: {exc}"
    return row
