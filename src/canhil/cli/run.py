"""``canhil run``: the two ECUs as two OS processes on a real interface (SocketCAN ``vcan0``).

The processes are run by :func:`canhil.ecu.processes.run_two_processes`; this command passes its options to
each child and prints the merged summary. SIGINT/SIGTERM to ``canhil run`` stop both children cleanly (their
traces and summaries are written) and it exits 130.
"""

from __future__ import annotations

import argparse

from canhil.cli import _ecu_args as ea
from canhil.cli import _realtime as rt
from canhil.ecu.processes import run_two_processes
from canhil.ecu.runner import merge_summaries
from canhil.errors import InputError

COMMAND = "run"
HELP = "launch the vehicle and controller ECUs as two processes on a real interface (e.g. socketcan vcan0)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    rt.add_transport(p)
    rt.add_realtime(p)
    ea.add_vehicle(p)
    ea.add_controller(p)
    ea.add_common(p)


def _passthrough(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    common = ["--interface", args.interface, "--channel", args.channel, "--time-scale", str(args.time_scale)]
    if args.busy_wait:
        common.append("--busy-wait")
    if args.realtime:
        common.append("--realtime")
    if args.max_lateness is not None:
        common += ["--max-lateness", str(args.max_lateness)]
    if args.dbc:
        common += ["--dbc", args.dbc]
    veh = ["--bus", args.bus, "--scenario", args.scenario]
    for opt, value in (("--presets", args.presets), ("--mu", args.mu), ("--duration", args.duration),
                       ("--trace", args.trace)):
        if value is not None:
            veh += [opt, str(value)]
    for fault in args.vehicle_fault:
        veh += ["--vehicle-fault", fault]
    which = ["--controller", str(args.controller)] if args.controller else ["--law", args.law or "hinf"]
    veh += which
    ctl = [] if args.offset is None else ["--offset", str(args.offset)]
    ctl += which
    ctl += ["--unverified"] if args.unverified else []
    if args.period is not None:
        ctl += ["--period", str(args.period)]
    if args.event_triggered:
        ctl.append("--event-triggered")
    for fault in args.controller_fault:
        ctl += ["--controller-fault", fault]
    return common + veh, common + ctl


def run(args: argparse.Namespace) -> int:
    if args.interface == "virtual":
        raise InputError("the virtual interface works within one process only: use 'canhil sim' for the whole "
                         "loop in virtual time, or a real interface such as --interface socketcan --channel vcan0")
    ea.check_outputs(args)
    ea.vehicle_spec(args)  # validate scenario, preset and faults before starting anything
    ea.controller_spec(args)
    veh_args, ctl_args = _passthrough(args)
    done = run_two_processes(veh_args, ctl_args)
    summary = merge_summaries(done.vehicle, done.controller)
    summary["processes"] = {"vehicle_exit": done.vehicle_exit, "controller_exit": done.controller_exit}
    summary["law"] = done.controller.get("law") if done.controller else None
    ea.emit_summary(summary, args, ea.summary_text(summary))
    return 130 if done.interrupted else 0
