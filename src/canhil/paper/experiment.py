"""The run matrix: manoeuvres × controllers × networks × readings of u1max × plants, each an independent
virtual-time run.

Plants (:mod:`canhil.vehicle.plants`): the single-track plant the controllers were designed on always runs; a
``--plant mb`` adds the CommonRoad multi-body plant, a car the design never saw, and every claim is judged on
both.

Readings of the paper's u1max = 1125 N (see :mod:`canhil.vehicle.params`): ``axle`` uses the packaged
controller files (designed for |Fyf| ≤ 1125 N); ``wheel`` designs every law once per invocation for the
per-wheel reading (|Fyf| ≤ 2250 N), in this process while the axle runs are already going. Runs go to a
process pool (they share nothing); each worker also computes the run's measures, so only numbers, the 1 ms
series and the loop delays come back.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from canhil.bus.presets import BusPreset
from canhil.codec.network import open_network
from canhil.control.design import DEFAULT_TAU_MAX_S, BusRequirement, design_controller
from canhil.control.inner import default_inner
from canhil.control.law import LAWS, ControllerFile, default_controller_path, load_controller
from canhil.control.model import DesignPlant
from canhil.control.realloop import RealLoop, saturated_ringing
from canhil.ecu.runner import DEFAULT_OFFSET_S, ControllerSpec, VehicleSpec, simulate
from canhil.errors import CanhilError, FileAccessError, InputError
from canhil.paper.floor import tracking_floor
from canhil.paper.measures import demand_resolution, loop_delays_from_trace, run_measures
from canhil.vehicle.afi import design_model
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import ST, PlantSpec

IMPROVED = "hinf-tracking"
READINGS = ("axle", "wheel")
CONTROLLER_OFFSET_S = DEFAULT_OFFSET_S  # controller task phase: the same as `canhil sim` uses


@dataclass(frozen=True)
class LawInfo:
    label: str
    color: str


LAW_INFO: dict[str, LawInfo] = {
    "hinf": LawInfo("Controller 1 (H∞ SOF)", "tab:blue"),
    "lqr-paper": LawInfo("Controller 2 (LQR, paper tuning)", "tab:red"),
    "lqr": LawInfo("Bryson LQR", "tab:green"),
    IMPROVED: LawInfo("Controller 1 for tracking (H∞, weighted z)", "tab:purple"),
}


def comparison_laws() -> tuple[str, ...]:
    """Controller 1, Controller 2 as the paper tuned it, the Bryson LQR, and Controller 1 for tracking
    (hinf-tracking) when it ships."""
    laws = ("hinf", "lqr-paper", "lqr")
    if IMPROVED in LAWS and default_controller_path(IMPROVED).is_file():
        laws += (IMPROVED,)
    return laws


@dataclass(frozen=True)
class PaperConfig:
    """What ``canhil paper`` runs. ``quick``: the README's short version."""

    out: Path
    manoeuvres: tuple[str, ...] = ("slc", "dlc")
    laws: tuple[str, ...] | None = None  # None: :func:`comparison_laws`
    networks: tuple[str, ...] = ("ideal", "loaded")
    readings: tuple[str, ...] = READINGS
    presets: Path | None = None
    dbc: Path | None = None
    network: Path | None = None  # the network map (None: the packaged one), on ``dbc`` if given
    jobs: int = 2
    controller_offset_s: float = CONTROLLER_OFFSET_S
    quick: bool = False
    plants: tuple[PlantSpec, ...] = (ST,)  # the single-track plant first, always

    @classmethod
    def quick_run(cls, out: Path, **kw: Any) -> PaperConfig:
        """SLC only, Controller 1 and Controller 2 (paper tuning), ideal and loaded, the axle reading."""
        return cls(out=out, manoeuvres=("slc",), laws=("hinf", "lqr-paper"), readings=("axle",), quick=True, **kw)


@dataclass(frozen=True, order=True)
class RunKey:
    manoeuvre: str
    law: str
    network: str
    reading: str
    plant: str = "st"  # PlantSpec.text

    @property
    def id(self) -> str:
        base = f"{self.manoeuvre}_{self.law}_{self.network}_{self.reading}"
        return base if self.plant == "st" else f"{base}_{self.plant.replace(':', '-')}"


@dataclass(frozen=True)
class RunTask:
    key: RunKey
    scenario: Manoeuvre
    params: VehicleParams
    preset: BusPreset
    controller: ControllerFile
    trace: Path
    dbc: Path | None
    offset_s: float
    plant: PlantSpec = ST
    network: Path | None = None


@dataclass
class RunResult:
    key: RunKey
    measures: dict[str, Any]
    summary: dict[str, Any]
    series: dict[str, np.ndarray]
    delays_s: np.ndarray  # every loop delay the trace shows
    trace: Path
    seconds: float


@dataclass
class ControllerSet:
    """The controllers of one reading, and why a law is missing from it."""

    reading: str
    params: VehicleParams
    files: dict[str, ControllerFile] = field(default_factory=dict)
    source: dict[str, str] = field(default_factory=dict)  # "packaged" or "designed"
    missing: dict[str, str] = field(default_factory=dict)


def packaged_controllers(laws: Iterable[str]) -> ControllerSet:
    """The shipped controller files (the axle reading); each must be designed for the axle limit."""
    params = VehicleParams()
    out = ControllerSet("axle", params)
    for law in laws:
        cf = load_controller(default_controller_path(law))
        if abs(cf.u_max - params.u_max) > 1e-9:
            raise InputError(f"packaged controller {law!r} limits |Fyf| to {cf.u_max:g} N, not the axle "
                             f"reading's {params.u_max:g} N")
        out.files[law], out.source[law] = cf, "packaged"
    return out


def designed_controllers(laws: Iterable[str], reading: str, bus: BusRequirement) -> ControllerSet:
    """Every law designed for ``reading``'s limit (the H∞ designs take a few seconds each). ``bus`` is the
    :class:`canhil.control.design.BusRequirement` their real-loop margin is checked against; a law that fails
    it is still run (its file says so and the report shows it), since the experiment is there to show it."""

    params = VehicleParams(u_max_reading=reading)
    m = design_model(params)
    plant = DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca)
    out = ControllerSet(reading, params)
    for law in laws:
        try:
            out.files[law] = design_controller(law, plant, u_max=params.u_max, tau_max=DEFAULT_TAU_MAX_S,
                                               vehicle=params.to_dict(), inner=default_inner(params.cf),
                                               bus=bus, enforce=False)
            out.source[law] = "designed"
        except CanhilError as exc:
            out.missing[law] = f"not designed for the {reading} reading: {exc}"
    return out


def controllers_for(reading: str, laws: tuple[str, ...], bus: BusRequirement) -> ControllerSet:
    return packaged_controllers(laws) if reading == "axle" else designed_controllers(laws, reading, bus)


def prepare_output(out: Path) -> dict[str, Path]:
    """Create the output folders (figures, traces) and prove they can be written, before any run."""
    dirs = {"root": out, "figures": out / "figures", "traces": out / "traces"}
    try:
        for d in dirs.values():
            d.mkdir(parents=True, exist_ok=True)
        probe = out / ".canhil-write-test"
        probe.write_text("", encoding="ascii")
        probe.unlink()
    except OSError as exc:
        raise FileAccessError(f"cannot write the output folder {out}: {exc.strerror or exc}") from None
    return dirs


def run_one(task: RunTask) -> RunResult:
    """One run in virtual time with its trace, then its measures (in the worker: they are the costly part)."""

    started = time.perf_counter()
    vehicle = VehicleSpec(scenario=task.scenario, preset=task.preset, params=task.params, trace=task.trace,
                          record=True, plant=task.plant)
    controller = ControllerSpec(controller=task.controller, offset_s=task.offset_s)
    result = simulate(vehicle, controller, dbc=task.dbc, network=task.network)
    series = {k: np.asarray(v, dtype=float) for k, v in (result.series or {}).items()}
    contract = open_network(task.network, task.dbc).contract
    measures = run_measures(series, result.summary, resolution_n=demand_resolution(contract))
    delays = loop_delays_from_trace(task.trace, contract, command_timeout_s=vehicle.command_timeout_s)
    measures["loop_delay_trace"] = _trace_check(delays, result.summary.get("loop_delay_s", {}), contract.echo)
    measures["ringing_prediction"] = _ringing(task.controller, measures["loop_delay_s"].get("median_s"))
    if "plant_event" in result.summary:
        measures["plant_event"] = result.summary["plant_event"]
    if "roll" in series:  # what only the multi-body plant has: the speed it held, its roll and load transfer
        measures["body"] = _body_measures(series)
    return RunResult(task.key, measures, result.summary, series, delays, task.trace,
                     time.perf_counter() - started)


def _body_measures(series: dict[str, np.ndarray]) -> dict[str, float]:
    transfer = np.maximum(np.abs(series["fz_lf"] - series["fz_rf"]), np.abs(series["fz_lr"] - series["fz_rr"]))
    return {"vx_min_m_s": float(series["vx"].min()), "vx_max_m_s": float(series["vx"].max()),
            "peak_roll_deg": float(np.degrees(np.abs(series["roll"]).max())),
            "peak_axle_load_transfer_n": float(transfer.max()),
            "min_tyre_load_n": float(min(series[k].min() for k in ("fz_lf", "fz_rf", "fz_lr", "fz_rr")))}


def _ringing(cf: ControllerFile, median_delay_s: float | None) -> dict[str, Any] | None:
    """The real-loop model's prediction of the saturated ringing at this run's median loop delay (the plant
    runs the nominal rear stiffness, λ = 0); None when that loop is stable."""
    if median_delay_s is None:
        return None
    return saturated_ringing(RealLoop.from_file(cf.vehicle, cf.inner, cf.K), 0.0, median_delay_s)


def _trace_check(delays: np.ndarray, ecu: dict[str, Any], echo: bool = True) -> dict[str, Any]:
    """The trace's loop delays against the vehicle ECU's own statistics (µs timestamps, so ≤ ~1 µs apart). Without
    an echo a trace cannot tell which sample a command used (:mod:`canhil.trace.review`): not compared."""
    out: dict[str, Any] = {"count": int(delays.size), "ecu_count": ecu.get("count")}
    if not echo:
        return out | {"agrees": None, "note": "the command has no echo: a trace cannot tell the sample it used"}
    if delays.size and ecu.get("max_s") is not None:
        out["max_s"] = float(delays.max())
        out["max_diff_s"] = abs(float(delays.max()) - ecu["max_s"])
        out["min_diff_s"] = abs(float(delays.min()) - ecu["min_s"])
    out["agrees"] = out["count"] == out["ecu_count"] and out.get("max_diff_s", 0.0) < 2e-6 \
        and out.get("min_diff_s", 0.0) < 2e-6
    return out


def execute(batches: Iterable[list[RunTask]], jobs: int, done: Callable[[RunResult], None]) -> list[RunResult]:
    """Run every task of every batch (``jobs`` processes; 1: in this process), calling ``done`` as each ends;
    results come in completion order.

    Batches are taken one at a time, so work that produces a later batch (a design) overlaps earlier runs.
    """
    results = []
    if jobs <= 1:
        for batch in batches:
            for task in batch:
                results.append(run_one(task))
                done(results[-1])
        return results
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("fork")) as pool:
        futures = [pool.submit(run_one, task) for batch in batches for task in batch]
        for future in as_completed(futures):
            results.append(future.result())
            done(results[-1])
    return results


def default_jobs() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def build_tasks(cfg: PaperConfig, controllers: ControllerSet, scenarios: dict[str, Manoeuvre],
                presets: dict[str, BusPreset], traces: Path) -> list[RunTask]:
    tasks = []
    for plant in cfg.plants:
        for man in cfg.manoeuvres:
            for law, cf in controllers.files.items():
                for net in cfg.networks:
                    key = RunKey(man, law, net, controllers.reading, plant.text)
                    tasks.append(RunTask(key, scenarios[man], controllers.params, presets[net], cf,
                                         traces / f"{key.id}.log", cfg.dbc, cfg.controller_offset_s, plant,
                                         cfg.network))
    return tasks


def task_batches(cfg: PaperConfig, laws: tuple[str, ...], scenarios: dict[str, Manoeuvre],
                 presets: dict[str, BusPreset], traces: Path, sets: dict[str, ControllerSet],
                 bus: BusRequirement, floors: dict[tuple[str, str], Any],
                 also: Callable[[str], None] | None = None) -> Iterator[list[RunTask]]:
    """One batch per reading; the controllers of a reading are prepared only when its batch is asked for,
    and its tracking floors (:mod:`canhil.paper.floor`) and ``also(reading)`` (the other plants' work) right
    after, while the runs already go."""
    previous = None

    def after(reading: str) -> None:
        floors.update({(reading, m): tracking_floor(scenarios[m], sets[reading].params) for m in scenarios})
        if also is not None:
            also(reading)

    for reading in cfg.readings:
        sets[reading] = controllers_for(reading, laws, bus)
        if previous is not None:
            after(previous)
        yield build_tasks(cfg, sets[reading], scenarios, presets, traces)
        previous = reading
    if previous is not None:
        after(previous)
