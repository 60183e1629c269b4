"""``canhil vehicle``: the vehicle-dynamics ECU (plant, sensors, restbus, bus timing) in real time."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from canhil.cli import _dut
from canhil.cli import _ecu_args as ea
from canhil.cli import _realtime as rt
from canhil.codec.dbc import default_dbc_path
from canhil.codec.messages import Contract
from canhil.codec.network import load_network
from canhil.ecu.budget import loop_delay_budget
from canhil.ecu.realtime_runner import run_realtime
from canhil.files import write_text

COMMAND = "vehicle"
EXIT_AT_ONCE = True  # a signal ends it within a second: no interpreter teardown after the summary
HELP = "run the vehicle-dynamics ECU (the HIL side) in real time on a python-can interface"


def add_arguments(p: argparse.ArgumentParser) -> None:
    rt.add_transport(p)
    rt.add_realtime(p)
    ea.add_vehicle(p)
    ea.add_secoc(p, payload_counts=True)
    ea.add_controller_file(p, what=": the vehicle reports and checks its u_max",
                           default="(default: none, the vehicle then reports the limit as unknown, unless --u-max)",
                           dut=False)
    _dut.add_verdict(p)
    ea.add_common(p)


def run(args: argparse.Namespace) -> int:
    ea.check_outputs(args)
    started = time.perf_counter()
    spec = ea.vehicle_spec(args)
    series: dict[str, Any] = {}
    summary = run_realtime(spec, args.interface, args.channel, time_scale=args.time_scale,
                           dbc=args.dbc, on_ready=rt.ready_callback(args.ready_file),
                           busy_wait=args.busy_wait, max_lateness_s=args.max_lateness,
                           realtime=args.realtime, on_finish=lambda ecu: series.update(ecu.series or {}))
    summary["scenario"] = spec.scenario.name
    if args.series_file is not None:  # for canhil run, which judges the run with the controller's summary
        write_text(args.series_file, json.dumps(series), "series file")
    text, status = ea.summary_text(summary), 0
    if _dut.wants_verdict(args):
        dbc = args.dbc if args.dbc is not None else default_dbc_path()
        db = load_network(dbc)
        # the vehicle does not know the controller's task: the bound assumes the DBC's command period
        budget = loop_delay_budget(db, Contract.from_database(db, path=dbc), spec.preset, sensor_period_s=None,
                                   controller_period_s=None, event_triggered=False).to_dict()
        status, verdict = _dut.judge_and_report(args, COMMAND, summary, series, spec, started, budget)
        text += "\n" + verdict
    ea.emit_summary(summary, args, text)
    return status
