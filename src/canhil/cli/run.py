"""``canhil run``: the two ECUs as two OS processes on a real interface (SocketCAN ``vcan0``).

The processes are run by :func:`canhil.ecu.processes.run_two_processes`; this command passes its options to
each child and prints the merged summary. SIGINT/SIGTERM to ``canhil run`` stop both children cleanly (their
traces and summaries are written) and it exits 130. ``--attack`` starts an attacker process too
(``canhil attack run``); the summary then says what it sent and which commands the vehicle used from whom.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from canhil.cli import _dut
from canhil.cli import _ecu_args as ea
from canhil.cli import _realtime as rt
from canhil.cli import _view as vw
from canhil.cli._common import MAX_DURATION_S
from canhil.codec.network import open_network
from canhil.ecu.attacker import attribute_commands
from canhil.ecu.processes import READY_TIMEOUT_S, run_two_processes
from canhil.ecu.runner import ControllerSpec, VehicleSpec, delay_budget, merge_summaries
from canhil.errors import InputError, NotBuiltError
from canhil.files import read_json
from canhil.secure.attacks import BUS_OFF_NOT_BUILT, AttackSpec

COMMAND = "run"
EXIT_AT_ONCE = True  # a signal ends it within a second: no interpreter teardown after the summary
HELP = "launch the vehicle and controller ECUs as two processes on a real interface (e.g. socketcan vcan0)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    rt.add_transport(p, interface_help="python-can interface both processes share, e.g. socketcan (not virtual, "
                                       "which reaches only its own process: canhil sim runs the loop in one)")
    rt.add_realtime(p)
    ea.add_vehicle(p, wire=True)
    ea.add_controller(p)
    ea.add_secoc(p)
    ea.add_attack(p, "start an attacker process too (canhil attack run): injection, replay or flood, START-END "
                     "from when the loop runs (repeatable)")
    _dut.add_verdict(p)
    ea.add_common(p)
    vw.add_view(p)


def _transport(args: argparse.Namespace) -> list[str]:
    """The options every child gets: the same interface, time scale, lateness bound and DBC."""
    common = ["--interface", args.interface, "--channel", args.channel, "--time-scale", str(args.time_scale)]
    if args.busy_wait:
        common.append("--busy-wait")
    if args.max_lateness is not None:
        common += ["--max-lateness", str(args.max_lateness)]
    if args.dbc:
        common += ["--dbc", args.dbc]
    if args.network is not None:
        common += ["--network", str(args.network)]
    return common


def _passthrough(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    common = _transport(args) + (["--realtime"] if args.realtime else [])
    veh = ["--bus", args.bus, "--scenario", args.scenario, "--plant", args.plant]
    for opt, value in (("--presets", args.presets), ("--plant-map", args.plant_map), ("--mu", args.mu),
                       ("--duration", args.duration), ("--trace", args.trace)):
        if value is not None:
            veh += [opt, str(value)]
    for fault in args.vehicle_fault:
        veh += ["--vehicle-fault", fault]
    if args.controller_py is not None:
        which = ["--controller-py", args.controller_py]
    else:
        which = ["--controller", str(args.controller)] if args.controller else ["--law", args.law or "hinf"]
    dut = _dut.load_dut(args)
    veh += ["--u-max", repr(dut.u_max)] if dut is not None else which  # the vehicle does not run the controller
    ctl = [] if args.offset is None else ["--offset", str(args.offset)]
    ctl += which
    if args.fmu_map is not None:
        ctl += ["--fmu-map", str(args.fmu_map)]
    ctl += ["--unverified"] if args.unverified else []
    if args.period is not None:
        ctl += ["--period", str(args.period)]
    if args.event_triggered:
        ctl.append("--event-triggered")
    for fault in args.controller_fault:
        ctl += ["--controller-fault", fault]
    if args.secoc is not None:
        veh += ["--secoc", str(args.secoc)]
        ctl += ["--secoc", str(args.secoc)]
    if args.attack:
        veh.append("--payload-counts")
        ctl.append("--payload-counts")
    return common + veh, common + ctl


def _attackers(args: argparse.Namespace, attacks: list[AttackSpec], bitrate: int | None,
               run_s: float) -> list[list[str]]:
    """``canhil attack run`` options of each attack: the same transport and time scale, the vehicle's bit rate
    (on the wire, whose bit rate the vehicle does not know, the attacker's default), and a wait for the loop as
    long as the vehicle may take to start and run (this run stops the attackers)."""
    wait_s = min(MAX_DURATION_S, READY_TIMEOUT_S + run_s)
    common = [*_transport(args), *(["--bitrate", str(bitrate)] if bitrate is not None else []), "--wait", str(wait_s)]
    for attack in attacks:
        if attack.kind == "busoff":
            raise NotBuiltError(BUS_OFF_NOT_BUILT)
    return [[*common, text] for text in args.attack]


def run(args: argparse.Namespace) -> int:
    if args.interface == "virtual":
        raise InputError("the virtual interface works within one process only: use 'canhil sim' for the whole "
                         "loop in virtual time, or a real interface such as --interface socketcan --channel vcan0")
    ea.check_outputs(args)
    started = time.perf_counter()
    # validate scenario, preset, faults, keys and network before starting anything
    vehicle = ea.vehicle_spec(args, wire=True)
    ea.refuse_view_on_wire(args, vehicle)
    controller = ea.controller_spec(args)
    db, contract = open_network(args.network, args.dbc)
    vehicle.check(db, contract, controller.period_s, controller.event_triggered)
    controller.check(db, contract)
    bitrate = vehicle.preset.bitrate if vehicle.preset is not None else None
    attackers = _attackers(args, [AttackSpec.parse(a) for a in args.attack], bitrate, vehicle.duration_ns / 1e9)
    veh_args, ctl_args = _passthrough(args)
    judged = _dut.wants_verdict(args)
    # the wire's own timing has no analytical bound here (and the view, which shows it, is not built for it)
    bounded = (judged or args.view is not None) and vehicle.preset is not None
    budget = delay_budget(db, contract, vehicle, controller) if bounded else None
    with vw.serving(args, COMMAND) as server, tempfile.TemporaryDirectory(prefix="canhil-run-series-") as tmp:
        series_file = Path(tmp) / "series.json"
        if judged:
            veh_args += ["--series-file", str(series_file)]
        fds: tuple[int, ...] = ()
        if server is not None:  # the vehicle ECU owns the bus: its tap feeds the view this process serves
            fds_arg, fds = server.child_fds()
            veh_args += ["--view-fds", fds_arg]
            if budget.bounded:
                veh_args += ["--view-bound", repr(budget.total_s)]
        done = run_two_processes(veh_args, ctl_args, attackers, vehicle_fds=fds)
        series = read_json(series_file, "series file") if judged else None
        summary, status = _summary(args, done, attackers, vehicle, controller, series, budget, started)
        vw.hold(server, args, summary)
    return 130 if done.interrupted else status


def _summary(args: argparse.Namespace, done, attackers: list[list[str]], vehicle: VehicleSpec,
             controller: ControllerSpec, series: dict | None, budget, started: float) -> tuple[dict, int]:
    """The merged summary of the two (or more) processes, printed with the verdict when one is asked for, and
    the exit status."""
    used = attribute_commands(done.vehicle, done.controller)
    summary = merge_summaries(done.vehicle, done.controller)
    summary["processes"] = {"vehicle_exit": done.vehicle_exit, "controller_exit": done.controller_exit}
    summary["law"] = done.controller.get("law") if done.controller else None
    if attackers:
        summary["attacks"] = [a if a is not None else {"attack": text, "frames_sent": None}
                              for a, text in zip(done.attackers, args.attack)]
        summary["processes"]["attacker_exits"] = done.attacker_exits
        summary["commands_used_by_sender"] = used
    text, status = ea.summary_text(summary) + ea.security_text(summary), 0
    if series is not None and not done.interrupted:
        status, verdict = _dut.judge_and_report(args, COMMAND, summary, series, vehicle, started,
                                                None if budget is None else budget.to_dict())
        text += "\n" + verdict
    ea.emit_summary(summary, args, text)
    _dut.print_tracebacks(summary, COMMAND)
    return summary, status
