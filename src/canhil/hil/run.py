"""One run of a controller under test: in virtual time (:func:`run`) or on the wall clock (:func:`run_realtime`).

Both put the user's controller in canhil's controller ECU (:mod:`canhil.ecu.dut`) and the vehicle ECU on the
emulated bus, exactly as ``canhil sim`` and ``canhil run`` do for the packaged laws, record the 1 ms series, and
judge the run (:func:`canhil.hil.verdict.judge`) against the tracking floor of its manoeuvre.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from canhil.bus.presets import BusPreset, get_preset
from canhil.clock import RealTimeClock
from canhil.codec.network import open_network
from canhil.ecu.dut import Dut
from canhil.ecu.realtime_runner import run_realtime as run_ecu_realtime
from canhil.ecu.runner import ControllerSpec, VehicleSpec, delay_budget, merge_summaries, simulate
from canhil.errors import InputError
from canhil.hil.controller import as_dut
from canhil.hil.floor import Floor, tracking_floor
from canhil.hil.fmu_controller import FmuController
from canhil.hil.verdict import Verdict, judge
from canhil.vehicle.manoeuvres import Manoeuvre, get_manoeuvre
from canhil.vehicle.mb_params import PAPER, mb_params
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import parse_plant

MAX_DURATION_S = 86_400.0  # a day of emulated time, as the command line allows
KEY_METRICS = ("rms_yaw_error_deg_s", "peak_yaw_error_deg_s", "max_abs_fyf_n", "max_abs_fyf_demand_n",
               "commands_applied", "saturated_fraction")
_channels = itertools.count()


@dataclass(frozen=True)
class Fault:
    """One kind of fault of the controller under test (see :mod:`canhil.ecu.dut`): how often, first and last
    time (s), the first occurrence's message and, for an exception, the user's traceback (canhil's frames left
    out)."""

    kind: str
    count: int
    first_s: float
    last_s: float
    message: str
    traceback: str | None


@dataclass(frozen=True)
class RunResult:
    """What one run gave.

    * ``metrics`` — the run's summary, with the keys of ``canhil sim --json`` (``rms_yaw_error_deg_s``,
      ``peak_yaw_error_deg_s``, ``max_abs_fyf_n``, ``commands_applied``, ``loop_delay_s``, ``fallback_events``,
      ...; the controller ECU's own under ``controller``, the controller under test's under
      ``controller["dut"]``);
    * ``series`` — the 1 ms series as numpy arrays: ``t`` (s), ``steer_request``, ``steer_cmd``,
      ``steer_actual`` (rad), ``fyf``, ``fyf_demand`` (N), ``vx``, ``vy`` (m/s), ``r``, ``r_ref`` (rad/s),
      ``ay`` (m/s²), ``controlled`` (1 while the controller's commands steer);
    * ``trace`` — the candump log of the emulated wire, if one was asked for;
    * ``floor`` — the tracking floor of the manoeuvre (the best any controller could do with |Fyf| ≤ u_max);
    * ``verdict`` — the named checks (:class:`canhil.hil.Verdict`);
    * ``faults`` — what the controller did wrong, by kind (empty when nothing);
    * ``u_max``, ``u_max_source`` — the limit canhil clamped to, and whose it was (``"controller"``: its own
      ``u_max``; ``"vehicle"``: the vehicle's front-force limit, for a controller without one);
    * ``plant`` — the plant that ran, as ``--plant`` names it: ``"st"``, ``"mb:paper"``, ``"mb:bmw-320i"``, or the
      FMU's path.
    """

    metrics: dict[str, Any]
    series: dict[str, np.ndarray]
    trace: Path | None
    floor: Floor
    verdict: Verdict
    faults: dict[str, Fault]
    u_max: float
    u_max_source: str
    plant: str = "st"

    @property
    def passed(self) -> bool:
        """The verdict passed."""
        return self.verdict.passed

    def report(self) -> str:
        """A few lines for a test report: the key metrics, the faults, the verdict and the trace."""
        m = self.metrics
        d = m.get("loop_delay_s", {})
        dut = m.get("controller", {}).get("dut", {})
        lines = [f"canhil: {dut.get('name', 'controller')} on {m.get('scenario')} over bus "
                 f"{m.get('bus', {}).get('name')}, plant {self.plant} ({m.get('mode')}, {m.get('duration_s', 0):g} s)",
                 "  " + ", ".join(f"{k} {_number(m.get(k))}" for k in KEY_METRICS),
                 f"  u_max {self.u_max:g} N ({self.u_max_source}), loop delay max "
                 f"{_number(None if not d.get('count') else 1e3 * d['max_s'])} ms, fallback events "
                 f"{m.get('fallback_events')}, tracking floor {self.floor.rms_yaw_error_deg_s:.3f} deg/s RMS"]
        for f in self.faults.values():
            lines.append(f"  fault {f.kind}: {f.count} times, first at {f.first_s:.3f} s: {f.message}")
            if f.traceback:
                lines += ["    " + line for line in f.traceback.rstrip().splitlines()]
        lines += ["  " + line for line in str(self.verdict).splitlines()]
        lines.append(f"  trace: {self.trace}" if self.trace is not None else "  trace: none written")
        return "\n".join(lines)


def run(controller: Any, *, scenario: str = "slc", bus: str = "loaded", duration_s: float | None = None,
        seed: int | None = None, trace: str | os.PathLike[str] | None = None, tracking_factor: float | None = None,
        presets: str | os.PathLike[str] | None = None, plant: str | os.PathLike[str] = "st",
        plant_map: str | os.PathLike[str] | None = None, network: str | os.PathLike[str] | None = None) -> RunResult:
    """Run ``controller`` in the loop, in deterministic virtual time: the same arguments give the same metrics.

    ``controller`` is an object with ``period_s`` and ``step(t_s, inputs)`` (see :class:`canhil.hil.Controller`),
    an :class:`FmuController`, or a path: ``file.fmu`` or ``file.py:NAME``. ``scenario`` is a manoeuvre (slc, dlc,
    step, sweep), ``bus`` a bus preset (``ideal``, ``loaded``, or one of ``presets``, a TOML file);
    ``duration_s`` defaults to the manoeuvre's. ``seed`` replaces the preset's seed, which draws its random
    restbus payloads (their stuffing changes frame lengths, so the delays), release offsets and jitter and bit
    errors where the preset has them; None keeps the preset's own. ``trace`` writes the emulated wire as a
    candump log. ``tracking_factor`` makes the verdict's ``tracking`` check fail above that multiple of the
    floor (without it the check is skipped). The controller's ``reset()``, if it has one, is called first.
    ``plant`` is the car the controller drives, as ``--plant`` names it: ``"st"`` (the single-track plant),
    ``"mb"`` (the CommonRoad multi-body model of the paper's car), ``"mb:SET"`` (a CommonRoad car) or the path of a
    co-simulation FMU, whose variables ``plant_map`` (a TOML file) maps when they are not named as canhil's (see
    docs/plants.md). ``network`` is a network map (a TOML file: which message and signal of your DBC plays each
    role; None: the packaged network): ``inputs`` then hold the roles under canhil's names and the roles' own
    (``yaw_rate``...) in SI units, and under your DBC's names in its units.
    """
    dut, owned = _dut(controller)
    try:
        vehicle, spec, man = _specs(dut, scenario, bus, duration_s, seed, trace, presets, plant, plant_map)
        result = simulate(vehicle, spec, network=network)
        summary = _finish(result.summary, man)
        series = {k: np.asarray(v, dtype=float) for k, v in (result.series or {}).items()}
    finally:
        if owned is not None:
            owned.close()
    return _result(summary, series, vehicle, dut, man, tracking_factor)


def run_realtime(controller: Any, *, interface: str = "virtual", channel: str | None = None, scenario: str = "slc",
                 bus: str = "loaded", duration_s: float | None = None, seed: int | None = None,
                 trace: str | os.PathLike[str] | None = None, time_scale: float = 1.0, realtime: bool = False,
                 tracking_factor: float | None = None, presets: str | os.PathLike[str] | None = None,
                 max_lateness_s: float | None = None, stuck_after_s: float = 5.0, plant: str | os.PathLike[str] = "st",
                 plant_map: str | os.PathLike[str] | None = None,
                 network: str | os.PathLike[str] | None = None) -> RunResult:
    """Run ``controller`` with both ECUs on the wall clock: its ``step`` meets real sleeps and lateness.

    The controller ECU runs in a thread of this process, the vehicle ECU in the calling thread, over python-can:
    ``interface="virtual"`` (one process; a channel of its own unless ``channel`` is given) or a real one such
    as ``"socketcan"`` with ``channel="vcan0"``. ``time_scale`` runs F times slower than real time;
    ``realtime`` asks Linux for a SCHED_FIFO priority, locked memory and a CPU per ECU (what it refuses is said
    on stderr). The vehicle ECU stops the run with :class:`canhil.errors.LatenessError` when one of its events
    runs more than ``max_lateness_s`` late (default: three controller periods): the host could not keep up.
    A step that takes longer than ``period_s`` is the controller's ``overrun`` fault (its command is
    not sent, the vehicle falls back); one that has not returned ``stuck_after_s`` after the vehicle's run ended
    is reported so and its thread left behind. The other arguments (``plant`` and ``plant_map`` among them) are
    :func:`run`'s; real time is not deterministic, so two runs differ.
    """
    dut, owned = _dut(controller)
    try:
        vehicle, spec, man = _specs(dut, scenario, bus, duration_s, seed, trace, presets, plant, plant_map)
        if channel is None:
            if interface != "virtual":
                raise InputError(f"interface {interface!r} needs a channel (e.g. vcan0)")
            channel = f"canhil-hil-{os.getpid()}-{next(_channels)}"
        ready, stop = threading.Event(), threading.Event()
        out: dict[str, Any] = {}

        def controller_ecu() -> None:
            try:
                out["summary"] = run_ecu_realtime(spec, interface, channel, stop=stop, on_ready=ready.set,
                                                  clock=RealTimeClock(time_scale), realtime=realtime,
                                                  network=network)
            except BaseException as exc:  # noqa: BLE001 - handed to the calling thread, which raises it
                out["error"] = exc
            finally:
                ready.set()

        thread = threading.Thread(target=controller_ecu, name="canhil controller ECU", daemon=True)
        thread.start()
        ready.wait()
        if "error" in out:
            raise out["error"]
        kept: dict[str, Any] = {}
        try:
            veh = run_ecu_realtime(vehicle, interface, channel, clock=RealTimeClock(time_scale), realtime=realtime,
                                   max_lateness_s=max_lateness_s, on_finish=lambda ecu: kept.update(ecu.series or {}),
                                   network=network)
        finally:
            stop.set()
            thread.join(stuck_after_s + 0.05 * time_scale)
        if "error" in out:
            raise out["error"]
        ctl = out.get("summary")
        if ctl is None:  # its step never returned: the thread is left, and the fault is all that is known of it
            end = veh["duration_s"]
            ctl = {"dut": {**dut.to_dict(), "faults": {"overrun": {
                "count": 1, "first_s": end, "last_s": end, "traceback": None,
                "message": f"step() had not returned {stuck_after_s:g} s after the run ended at {end:.3f} s: its "
                           "thread was left running"}}}}
        summary = merge_summaries(veh, ctl)
        db, contract = open_network(network)
        summary["loop_delay_budget"] = delay_budget(db, contract, vehicle, spec).to_dict()
        summary["tau_max_s"] = None
        summary = _finish(summary, man)
    finally:
        if owned is not None:
            owned.close()
    series = {k: np.asarray(v, dtype=float) for k, v in kept.items()}
    return _result(summary, series, vehicle, dut, man, tracking_factor)


def _dut(controller: Any) -> tuple[Dut, FmuController | None]:
    """The controller checked, and the FMU to close afterwards if this run opened it."""
    dut = as_dut(controller)
    owned = dut.obj if isinstance(dut.obj, FmuController) and dut.obj is not controller else None
    return dut, owned


def _specs(dut: Dut, scenario: str, bus: str, duration_s: float | None, seed: int | None,
           trace: str | os.PathLike[str] | None, presets: str | os.PathLike[str] | None,
           plant: str | os.PathLike[str], plant_map: str | os.PathLike[str] | None
           ) -> tuple[VehicleSpec, ControllerSpec, Manoeuvre]:
    if not isinstance(plant, (str, os.PathLike)):
        raise InputError(f"plant must be st, mb, mb:SET or the path of an FMU, got {plant!r}")
    plant_spec = parse_plant(os.fspath(plant), None if plant_map is None else os.fspath(plant_map))
    man = get_manoeuvre(scenario)
    preset: BusPreset = get_preset(bus, presets)
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise InputError(f"seed must be a whole number from 0 to 2**63 - 1, got {seed!r}")
        preset = preset.replace(seed=seed)
    if duration_s is not None and (isinstance(duration_s, bool) or not isinstance(duration_s, (int, float))
                                   or not math.isfinite(duration_s) or not 0.001 <= duration_s <= MAX_DURATION_S):
        raise InputError(f"duration_s must be from 0.001 to {MAX_DURATION_S:g} s, got {duration_s!r}")
    vehicle = VehicleSpec(scenario=man, preset=preset, duration_s=duration_s, record=True, u_max=dut.u_max,
                          trace=Path(trace) if trace is not None else None, plant=plant_spec)
    return vehicle, ControllerSpec(dut=dut), man


def _finish(summary: dict[str, Any], man: Manoeuvre) -> dict[str, Any]:
    summary["scenario"] = man.name
    summary["law"] = None  # a controller under test: named in controller["dut"]
    return summary


def _result(summary: dict[str, Any], series: dict[str, np.ndarray], vehicle: VehicleSpec, dut: Dut,
            man: Manoeuvre, tracking_factor: float | None) -> RunResult:
    floor = tracking_floor(man, _floor_car(vehicle, man).replace(u1max=dut.u_max, u_max_reading="axle"))
    verdict = judge(summary, series, floor=floor, tracking_factor=tracking_factor)
    faults = {kind: Fault(kind, f["count"], f["first_s"], f["last_s"], f["message"], f["traceback"])
              for kind, f in summary.get("controller", {}).get("dut", {}).get("faults", {}).items()}
    return RunResult(summary, series, vehicle.trace, floor, verdict, faults, dut.u_max, dut.u_max_source,
                     vehicle.plant.text)


def _floor_car(vehicle: VehicleSpec, man: Manoeuvre) -> VehicleParams:
    """The single-track car whose floor judges the run: a CommonRoad car's own (as ``canhil paper`` takes it), else
    the paper's car (the single-track plant's, the paper's car in MB form, and an FMU's, whose car canhil does not
    know)."""
    plant = vehicle.plant
    if plant.kind == "mb" and plant.vehicle_set != PAPER:
        return mb_params(plant.vehicle_set, man.params_for(vehicle.params)).single_track(vehicle.params)
    return vehicle.params


def _number(value: Any) -> str:
    if value is None:
        return "-"
    return f"{value:.4g}" if isinstance(value, float) else str(value)
