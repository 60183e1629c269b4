"""The command line's side of a controller under test and of the verdict: ``--controller-py FILE.py:NAME`` and
``--controller FILE.fmu``, ``--junit FILE.xml``.

The only modules of the command line that use :mod:`canhil.hil`, and they import it inside these functions:
canhil.hil loads numpy (the verdict's measures) and fmpy, which a run of a packaged law must not pay for at its
start.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from canhil.cli import _common as t
from canhil.ecu.dut import Dut
from canhil.ecu.runner import VehicleSpec
from canhil.errors import DutError

EXIT_VERDICT_FAILED = 3  # the run went through and its verdict failed (as canhil trace review and codesign say it)


def is_fmu(path: Path | None) -> bool:
    return path is not None and path.suffix == ".fmu"


def load_dut(args: argparse.Namespace) -> Dut | None:
    """The controller under test that ``--controller-py`` or ``--controller FILE.fmu`` names (loaded once per
    command), or None for a controller file or a packaged law."""
    if getattr(args, "_dut", None) is not None:
        return args._dut
    if not hasattr(args, "controller_py"):
        return None  # canhil vehicle: it does not run the controller
    source = getattr(args, "controller_py", None)
    fmu = getattr(args, "controller", None)
    if source is None and not is_fmu(fmu):
        if getattr(args, "fmu_map", None) is not None:
            raise DutError("--fmu-map maps the variables of --controller FILE.fmu: give the FMU too")
        return None
    from canhil.hil.controller import as_dut
    from canhil.hil.fmu_controller import FmuController

    try:
        if source is not None:
            if getattr(args, "fmu_map", None) is not None:
                raise DutError("--fmu-map maps the variables of an FMU, not of --controller-py")
            dut = as_dut(source)
        else:
            dut = as_dut(FmuController(fmu, args.fmu_map))
    except DutError as exc:
        if exc.user_traceback:
            print(exc.user_traceback, file=sys.stderr, end="")
        raise
    args._dut = dut
    return dut


def fault_lines(summary: dict[str, Any]) -> list[str]:
    """What the controller under test is and what it did wrong, for the text summary."""
    dut = summary.get("controller", {}).get("dut")
    if not dut:
        return []
    whose = "its own" if dut["u_max_source"] == "controller" else "the vehicle's: it has no u_max"
    lines = [f"  controller {dut['name']}, period {1e3 * dut['period_s']:g} ms, u_max {dut['u_max_n']:g} N ({whose})"]
    for kind, f in dut.get("faults", {}).items():
        lines.append(f"  controller fault {kind}: {f['count']} times"
                     + (f", first at {f['first_s']:.3f} s" if f.get("first_s") is not None else "")
                     + f": {f['message']}")
    return lines


def print_tracebacks(summary: dict[str, Any], command: str) -> None:
    """The user's own traceback of each kind of exception their controller raised, on stderr."""
    dut = summary.get("controller", {}).get("dut") or {}
    for kind, f in dut.get("faults", {}).items():
        if f.get("traceback"):
            print(f"canhil {command}: the controller's {kind} first at {f['first_s']:.3f} s:\n{f['traceback']}",
                  file=sys.stderr, end="")


def add_verdict(p: argparse.ArgumentParser) -> None:
    p.add_argument("--junit", type=Path, metavar="FILE.xml",
                   help="judge the run and write the verdict as JUnit XML, one test case per check; exit status "
                        f"{EXIT_VERDICT_FAILED} when a check fails")
    p.add_argument("--tracking-factor", type=t.number(1.0, 1e6, unit=""), metavar="F",
                   help="the verdict's tracking check fails above F times the manoeuvre's tracking floor "
                        "(default: the check is skipped)")
    p.add_argument("--series-file", type=Path, help=argparse.SUPPRESS)  # canhil run: the vehicle's 1 ms series


def wants_verdict(args: argparse.Namespace) -> bool:
    return getattr(args, "junit", None) is not None


def judge_and_report(args: argparse.Namespace, command: str, summary: dict[str, Any],
                     series: dict[str, list[float]] | None, vehicle: VehicleSpec, started: float,
                     budget: dict[str, Any] | None = None) -> tuple[int, str]:
    """The verdict of a finished run, written to ``--junit`` and put in the summary: the exit status it gives and
    its text."""
    import numpy as np

    from canhil.hil.floor import tracking_floor
    from canhil.hil.junit import write_junit
    from canhil.hil.verdict import judge

    u_max = summary.get("u_max_n")
    params = vehicle.params if u_max is None else vehicle.params.replace(u1max=u_max, u_max_reading="axle")
    floor = tracking_floor(vehicle.scenario, params)
    arrays = {k: np.asarray(v, dtype=float) for k, v in series.items()} if series else None
    verdict = judge(summary, arrays, floor=floor, budget=budget, tracking_factor=args.tracking_factor)
    dut = summary.get("controller", {}).get("dut")
    who = dut["name"] if dut else summary.get("law") or "controller"
    suite = f"canhil {command} {vehicle.scenario.name} {vehicle.bus_name}"
    props = {"command": command, "scenario": vehicle.scenario.name, "bus": vehicle.bus_name, "controller": who,
             "u_max_n": u_max, "tracking_floor_deg_s": f"{floor.rms_yaw_error_deg_s:.6g}",
             **{k: summary.get(k) for k in ("rms_yaw_error_deg_s", "peak_yaw_error_deg_s", "max_abs_fyf_n",
                                            "commands_applied", "saturated_fraction")}}
    write_junit(args.junit, suite, verdict, properties=props, time_s=time.perf_counter() - started)
    summary["verdict"] = verdict.to_dict()
    text = "\n".join("  " + line for line in str(verdict).splitlines()) + f"\n  JUnit report: {args.junit}"
    return (0 if verdict.passed else EXIT_VERDICT_FAILED), text
