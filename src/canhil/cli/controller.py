"""``canhil controller``: the lateral-controller ECU in real time, until SIGINT/SIGTERM or ``--duration``."""

from __future__ import annotations

import argparse

from canhil.cli import _common as t
from canhil.cli import _dut
from canhil.cli import _ecu_args as ea
from canhil.cli import _realtime as rt
from canhil.ecu.realtime_runner import run_realtime

COMMAND = "controller"
EXIT_AT_ONCE = True  # a signal ends it within a second: no interpreter teardown after the summary
HELP = "run the lateral-controller ECU in real time on a python-can interface"


def add_arguments(p: argparse.ArgumentParser) -> None:
    rt.add_transport(p)
    rt.add_realtime(p)
    ea.add_controller(p, required=True)
    ea.add_secoc(p, payload_counts=True)
    p.add_argument("--duration", type=t.duration, metavar="S",
                   help="stop after S seconds (default: on a signal)")
    ea.add_common(p)


def run(args: argparse.Namespace) -> int:
    ea.check_outputs(args)

    spec = ea.controller_spec(args)
    summary = run_realtime(spec, args.interface, args.channel, time_scale=args.time_scale,
                           duration_s=args.duration, dbc=args.dbc, network=args.network,
                           on_ready=rt.ready_callback(args.ready_file),
                           busy_wait=args.busy_wait, max_lateness_s=args.max_lateness,
                           realtime=args.realtime)
    summary["law"] = spec.controller.law if spec.controller is not None else None
    ea.emit_summary(summary, args, controller_text(summary))
    _dut.print_tracebacks({"controller": summary}, COMMAND)
    return 0


def controller_text(s: dict) -> str:
    n_err = sum(n for kinds in s.get("e2e_errors", {}).values() for n in kinds.values())
    name = s.get("law") or s.get("dut", {}).get("name")
    return "\n".join([
        f"controller {name} stopped after {s.get('duration_s', 0):.3g} s in {s.get('status')}: "
        f"commands {s.get('commands')}, E2E errors {n_err}, fallback events {s.get('fallback_events')}",
        *ea.lateness_lines(s), *_dut.fault_lines({"controller": s})])
