"""``canhil synth``: design a lateral controller, verify it independently and write its controller file."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from canhil.bus.presets import get_preset
from canhil.cli._common import format_table, number, print_json
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract
from canhil.control.design import DEFAULT_TAU_MAX_S, LAW_TABLE, BusRequirement, design_controller
from canhil.control.inner import default_inner
from canhil.control.law import (
    LAWS,  # light: the runtime module, no numpy
    save_controller,
)
from canhil.control.model import DesignPlant, require_stabilisable
from canhil.ecu.budget import loop_delay_budget
from canhil.errors import InputError, NotBuiltError
from canhil.files import check_writable
from canhil.vehicle.afi import design_model, paper_augmentation
from canhil.vehicle.params import VehicleParams

COMMAND = "synth"
HELP = "design a lateral controller (H-infinity LMI or LQR), verify it and write its controller file"
DESCRIPTION = (
    "Design the yaw-rate controller for the vehicle's AFI model, check the LMI certificate and verify the "
    "gain independently for every rear-stiffness lambda in [-1, 1]: on the AFI model (poles, delay margin, DDE "
    "roots) and on the loop the ECUs run (inner force loop, actuator, controller period, loop delay), whose "
    "margin must cover the bus's worst-case loop delay plus half a period. Prints a summary; with -o writes "
    "the controller file a controller ECU runs. Exit status 0 when the design is verified, 3 when it fails the "
    "verification (as canhil codesign; a failed design is written only for lqr-paper, the law kept to show the "
    "paper's oscillation), 1 on an error, 2 on a usage error."
)
EXIT_NOT_VERIFIED = 3  # the same status as canhil codesign's "not certified"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--law", choices=LAWS, default="hinf", help="control law (default: hinf)")
    parser.add_argument("--tau-max", type=number(1e-4, 1.0), metavar="S",
                        help=f"delay bound tau_max in s the design is made for (default {DEFAULT_TAU_MAX_S:g})")
    parser.add_argument("--u-max", type=number(1.0, 1e6, unit="N"), metavar="N",
                        help="front axle force limit |Fyf| in N (default: the vehicle's, 1125 N)")
    parser.add_argument("--reading", choices=("axle", "wheel"),
                        help="read u1max = 1125 N as the axle limit (default) or per wheel (doubled)")
    parser.add_argument("--rho", type=number(0.0, 1e6, low_open=True, unit=""), default=1.0, metavar="R",
                        help="level of the certified ellipsoid {xi' P xi <= rho} (default 1)")
    parser.add_argument("--augmentation", choices=("pi3", "paper"), default="pi3",
                        help="pi3: xi = [vy, r - r_d, int(r - r_d)] (default); paper: the printed 4-state")
    parser.add_argument("--bus", default="loaded", metavar="PRESET",
                        help="bus whose worst-case loop delay the real-loop margin must cover (default: loaded)")
    parser.add_argument("--presets", type=Path, metavar="FILE.toml", help="extra bus presets")
    parser.add_argument("-o", "--output", metavar="FILE.json",
                        help="write the controller file here (not written when a law that must verify fails)")
    parser.add_argument("--json", action="store_true", help="print the controller as JSON")


def vehicle_params(args: argparse.Namespace) -> VehicleParams:
    """The vehicle parameters the options describe (defaults: the paper's Table 1)."""
    changes: dict[str, Any] = {}
    if args.reading is not None:
        changes["u_max_reading"] = args.reading
    params = VehicleParams().replace(**changes)
    if args.u_max is not None:  # an explicit limit is the axle force itself
        params = params.replace(u1max=args.u_max, u_max_reading="axle")
    return params


def bus_requirement(name: str, presets: Path | None = None) -> BusRequirement:
    """The worst-case loop delay of bus preset ``name`` with the DBC's task periods, as a design requirement."""

    db = load_database(default_dbc_path())
    contract = Contract.from_database(db, path=default_dbc_path())
    budget = loop_delay_budget(db, contract, get_preset(name, presets), sensor_period_s=None,
                               controller_period_s=None, event_triggered=False)
    if not budget.bounded:
        raise InputError(f"bus {name}: the worst-case loop delay is unbounded (overloaded), nothing can cover it")
    return BusRequirement(name, budget.total_s)


def run(args: argparse.Namespace) -> int:
    if args.output:
        check_writable(args.output, "controller file")

    params = vehicle_params(args)
    if args.augmentation == "paper":
        A, B = paper_augmentation(params)
        what = "the paper's 4-state augmentation xi = [vy, r - r_d, int(vy), int(r - r_d)]"
        require_stabilisable(A, B, what)
        raise NotBuiltError("designs on the 4-state augmentation are not supported")
    m = design_model(params)
    plant = DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca)
    start = time.perf_counter()
    bus = bus_requirement(args.bus, args.presets)
    tau_max = args.tau_max if args.tau_max is not None else DEFAULT_TAU_MAX_S
    # not enforced: a failed verification is reported like a passed one, and decides the exit status
    cf = design_controller(args.law, plant, u_max=params.u_max, tau_max=tau_max, rho=args.rho,
                           vehicle=params.to_dict(), inner=default_inner(params.cf), bus=bus, enforce=False)
    seconds = time.perf_counter() - start
    verified = bool(cf.verification["ok"])
    output = args.output if verified or not LAW_TABLE[args.law].must_verify else None
    if output:
        save_controller(cf, output)
    status = 0 if verified else EXIT_NOT_VERIFIED
    if not verified:
        print(f"canhil synth: {cf.law} {_failure(cf.verification)}", file=sys.stderr)
    if args.json:
        print_json({"output": output, "seconds": seconds, **cf.to_dict()})
        return status
    print(format_table(_summary_rows(cf, seconds, output, args.output), ("quantity", "value", "unit")))
    return status


def _summary_rows(cf: Any, seconds: float, output: str | None, asked: str | None) -> list[dict[str, Any]]:
    ver = cf.verification
    rows = [
        {"quantity": "law", "value": cf.law},
        {"quantity": "K[vy]", "value": cf.K[0], "unit": "N/(m/s)"},
        {"quantity": "K[r_err]", "value": cf.K[1], "unit": "N/(rad/s)"},
        {"quantity": "K[int_r_err]", "value": cf.K[2], "unit": "N/rad"},
        {"quantity": "u_max", "value": cf.u_max, "unit": "N"},
        {"quantity": "tau_max", "value": cf.tau_max, "unit": "s"},
    ]
    if cf.gamma is not None:
        design = cf.raw.get("design", {})
        ell = cf.certificate["ellipsoid"]["half_width"]
        rows += [
            {"quantity": "gamma", "value": cf.gamma},
            {"quantity": "gamma_min", "value": design.get("gamma_min")},
            {"quantity": "rho", "value": cf.rho},
            {"quantity": "kappa", "value": cf.kappa},
            {"quantity": "solver", "value": cf.solver},
            {"quantity": "certificate", "value": "ok" if cf.certificate["ok"] else "FAILED"},
            {"quantity": "Omega |vy|", "value": ell[0], "unit": "m/s"},
            {"quantity": "Omega |r_err|", "value": math.degrees(ell[1]), "unit": "deg/s"},
            {"quantity": "Omega |int_r_err|", "value": math.degrees(ell[2]), "unit": "deg"},
        ]
    real = ver["real_loop"]
    rows += [
        {"quantity": "AFI delay margin (min over lambda)", "value": cf.delay_margin_s, "unit": "s"},
        {"quantity": "real-loop margin (min over lambda)", "value": real["loop_delay_margin_s"], "unit": "s"},
        {"quantity": "real-loop crossover", "value": real["crossover_hz"], "unit": "Hz"},
        {"quantity": f"needed on bus {real['bus']}", "value": real["required_s"], "unit": "s"},
        {"quantity": "verification", "value": "ok" if ver["ok"] else _failure(ver)},
        {"quantity": "design time", "value": seconds, "unit": "s"},
        {"quantity": "written to", "value": output or (f"(not written: {cf.law} failed its verification)" if asked
                                                       else "(not written: use -o FILE.json)")},
    ]
    return rows


def _failure(ver: dict[str, Any]) -> str:
    if not ver["afi_ok"]:
        return "FAILS (AFI delay margin below tau_max)"
    real = ver["real_loop"]
    return (f"FAILS (real-loop margin {1e3 * real['loop_delay_margin_s']:.1f} ms, bus {real['bus']} needs "
            f"{1e3 * real['required_s']:.1f} ms: its worst case + half a period)")
