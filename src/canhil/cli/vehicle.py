"""``canhil vehicle``: the vehicle-dynamics ECU (plant, sensors, restbus, bus timing) in real time."""

from __future__ import annotations

import argparse

from canhil.cli import _ecu_args as ea
from canhil.cli import _realtime as rt
from canhil.ecu.realtime_runner import run_realtime

COMMAND = "vehicle"
EXIT_AT_ONCE = True  # a signal ends it within a second: no interpreter teardown after the summary
HELP = "run the vehicle-dynamics ECU (the HIL side) in real time on a python-can interface"


def add_arguments(p: argparse.ArgumentParser) -> None:
    rt.add_transport(p)
    rt.add_realtime(p)
    ea.add_vehicle(p)
    ea.add_secoc(p, payload_counts=True)
    ea.add_controller_file(p, what=": the vehicle reports and checks its u_max",
                           default="(default: none, the vehicle then reports the limit as unknown)")
    ea.add_common(p)


def run(args: argparse.Namespace) -> int:
    ea.check_outputs(args)

    spec = ea.vehicle_spec(args)
    summary = run_realtime(spec, args.interface, args.channel, time_scale=args.time_scale,
                           dbc=args.dbc, on_ready=rt.ready_callback(args.ready_file),
                           busy_wait=args.busy_wait, max_lateness_s=args.max_lateness,
                           realtime=args.realtime)
    summary["scenario"] = spec.scenario.name
    ea.emit_summary(summary, args, ea.summary_text(summary))
    return 0
