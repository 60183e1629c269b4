"""``canhil sim``: the whole loop (both ECUs, the emulated bus, the plant) in deterministic virtual time."""

from __future__ import annotations

import argparse
import sys
import time

from canhil.cli import _dut
from canhil.cli import _ecu_args as ea
from canhil.cli import _view as vw
from canhil.ecu.runner import loop_budget, simulate
from canhil.secure.attacks import AttackSpec
from canhil.view.tap import ViewTap

COMMAND = "sim"
HELP = "run both ECUs over the emulated bus in virtual time (one process)"
NO_TEARDOWN = True  # nothing is left to close once the summary is out (see canhil.cli.entry)


def add_arguments(p: argparse.ArgumentParser) -> None:
    ea.add_vehicle(p)
    ea.add_controller(p)
    ea.add_common(p)
    ea.add_secoc(p)
    ea.add_attack(p, "an attacker node on the bus: injection, replay, flood, busoff (repeatable)")
    _dut.add_verdict(p)
    p.add_argument("--python-can", action="store_true",
                   help="hand the frames between the two ECUs over python-can's virtual interface instead of the "
                        "in-process channel: the same frames and results, slower (python-can copies every frame)")
    vw.add_view(p, speed=True)


def run(args: argparse.Namespace) -> int:
    ea.check_outputs(args)
    started = time.perf_counter()
    vehicle = ea.vehicle_spec(args)
    controller = ea.controller_spec(args)
    vehicle.attacks = tuple(AttackSpec.parse(a) for a in args.attack)
    with vw.serving(args, COMMAND) as server:
        tap = None if server is None else _tap(server, args, vehicle, controller)
        result = simulate(vehicle, controller, dbc=args.dbc, network=args.network, python_can=args.python_can,
                          attach=None if tap is None else tap.attach)
        s = result.summary
        cf = controller.controller
        warning = _margin_warning(cf, result.budget, s) if cf is not None else None
        s["scenario"] = vehicle.scenario.name
        s["law"] = cf.law if cf is not None else None
        text = ea.summary_text(s) + ea.security_text(s)
        status = 0
        if _dut.wants_verdict(args):
            status, verdict = _dut.judge_and_report(args, COMMAND, s, result.series, vehicle, started)
            text += "\n" + verdict
        ea.emit_summary(s, args, text)
        _dut.print_tracebacks(s, COMMAND)
        if warning:
            sys.stdout.flush()
            print(f"canhil sim: warning: {warning}", file=sys.stderr)
        vw.hold(server, args, s)
    return status


def _tap(server, args: argparse.Namespace, vehicle, controller) -> ViewTap:
    """The view's tap of this run, with the summary keys the run adds to the vehicle ECU's."""
    budget = loop_budget(vehicle, controller, dbc=args.dbc, network=args.network)
    extra = {"mode": "virtual-time", "duration_s": vehicle.duration_ns / 1e9, "scenario": vehicle.scenario.name,
             "law": None if controller.controller is None else controller.controller.law,
             "loop_delay_budget": budget.to_dict(), "tau_max_s": controller.tau_max}
    return ViewTap(server.link, command=COMMAND, speed=args.view_speed, extra=extra,
                   delay_bound_s=budget.total_s if budget.bounded else None)


def _margin_warning(cf, budget, summary: dict) -> str | None:
    """Warn when the bus can exceed what the controller was verified for: its real-loop margin (the largest
    loop delay its loop stays stable at) against the worst case plus half a period; τ̄ for an older file."""
    real = cf.verification.get("real_loop")
    if not real or not budget.bounded:
        return budget.warning(cf.tau_max)
    margin = real["loop_delay_margin_s"]
    needed = budget.total_s + budget.controller_period_s / 2
    summary["real_loop_margin_s"] = margin
    if margin >= needed:
        return None
    return (f"bus {budget.preset} can cause up to {1e3 * budget.total_s:.3f} ms of loop delay; the controller's "
            f"real-loop margin {1e3 * margin:.3f} ms does not cover it plus half a period "
            f"({1e3 * needed:.3f} ms): it may oscillate")
