"""``canhil sim``: the whole loop (both ECUs, the emulated bus, the plant) in deterministic virtual time."""

from __future__ import annotations

import argparse
import sys

from canhil.cli import _ecu_args as ea

COMMAND = "sim"
HELP = "run both ECUs over the emulated bus in virtual time (one process, python-can virtual interface)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    ea.add_vehicle(p)
    ea.add_controller(p)
    ea.add_common(p)


def run(args: argparse.Namespace) -> int:
    from canhil.ecu.runner import simulate

    vehicle = ea.vehicle_spec(args)
    controller = ea.controller_spec(args)
    result = simulate(vehicle, controller, dbc=args.dbc)
    s = result.summary
    warning = result.budget.warning(controller.controller.tau_max)
    s["scenario"] = vehicle.scenario.name
    s["law"] = controller.controller.law
    ea.emit_summary(s, args, ea.summary_text(s))
    if warning:
        sys.stdout.flush()
        print(f"canhil sim: warning: {warning}", file=sys.stderr)
    return 0
