"""``canhil vehicle``: the vehicle-dynamics ECU (plant, sensors, restbus, bus timing) in real time."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from canhil.cli import _dut
from canhil.cli import _ecu_args as ea
from canhil.cli import _realtime as rt
from canhil.cli import _view as vw
from canhil.ecu.realtime_runner import run_realtime
from canhil.ecu.runner import VehicleSpec, loop_budget
from canhil.files import write_text
from canhil.view.link import Link
from canhil.view.tap import ViewTap

COMMAND = "vehicle"
EXIT_AT_ONCE = True  # a signal ends it within a second: no interpreter teardown after the summary
HELP = "run the vehicle-dynamics ECU (the HIL side) in real time on a python-can interface"


def add_arguments(p: argparse.ArgumentParser) -> None:
    rt.add_transport(p)
    rt.add_realtime(p)
    ea.add_vehicle(p, wire=True)
    ea.add_secoc(p, payload_counts=True)
    ea.add_controller_file(p, what=": the vehicle reports and checks its u_max",
                           default="(default: none, the vehicle then reports the limit as unknown, unless --u-max)",
                           dut=False)
    _dut.add_verdict(p)
    ea.add_common(p)
    vw.add_view(p, hidden_fds=True)


def run(args: argparse.Namespace) -> int:
    ea.check_outputs(args)
    started = time.perf_counter()
    spec = ea.vehicle_spec(args, wire=True)
    ea.refuse_view_on_wire(args, spec)
    series: dict[str, Any] = {}
    with vw.serving(args, COMMAND) as server:
        tap = _tap(args, spec, server.link if server is not None else None)
        summary = run_realtime(spec, args.interface, args.channel, time_scale=args.time_scale,
                               dbc=args.dbc, network=args.network, on_ready=rt.ready_callback(args.ready_file),
                               busy_wait=args.busy_wait, max_lateness_s=args.max_lateness,
                               realtime=args.realtime, attach=None if tap is None else tap.attach,
                               on_finish=lambda ecu: series.update(ecu.series or {}))
        summary["scenario"] = spec.scenario.name
        if args.series_file is not None:  # for canhil run, which judges the run with the controller's summary
            write_text(args.series_file, json.dumps(series), "series file")
        text, status = ea.summary_text(summary), 0
        if _dut.wants_verdict(args):
            # the vehicle does not know the controller's task: the bound assumes the DBC's command period; on the
            # wire the timing is the real bus's own, which has no analytical bound here
            budget = None if spec.preset is None else \
                loop_budget(spec, dbc=args.dbc, network=args.network).to_dict()
            status, verdict = _dut.judge_and_report(args, COMMAND, summary, series, spec, started, budget)
            text += "\n" + verdict
        ea.emit_summary(summary, args, text)
        if tap is not None:  # under canhil run, the run's merged summary is the last word
            tap.finish(summary, final=args.view_fds is None)
        vw.hold(server, args)
    return status


def _tap(args: argparse.Namespace, spec: VehicleSpec, link: Link | None) -> ViewTap | None:
    """The view's tap: of this command's own view, or of the view ``canhil run`` serves (``--view-fds``)."""
    if link is None and args.view_fds is None:
        return None
    command = COMMAND if link is not None else "run"
    if link is None:
        link = Link.from_fds(args.view_fds)
    bound = args.view_bound
    if bound is None:
        budget = loop_budget(spec, dbc=args.dbc, network=args.network)
        bound = budget.total_s if budget.bounded else None
    extra = {"mode": "real-time", "scenario": spec.scenario.name, "duration_s": spec.duration_ns / 1e9}
    return ViewTap(link, command=command, extra=extra, delay_bound_s=bound)
