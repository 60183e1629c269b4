"""``canhil attack report``: attacks on the control loop with E2E only and with SecOC, and SecOC's cost."""

from __future__ import annotations

import argparse
from pathlib import Path

from canhil.bus.presets import get_preset
from canhil.cli import _common as t
from canhil.cli import _ecu_args as ea
from canhil.cli import _realtime as rt
from canhil.cli._common import print_json, write_text
from canhil.control.law import LAWS, default_controller_path, load_controller
from canhil.ecu.attacker import DEFAULT_WAIT_S, AttackerSpec
from canhil.ecu.realtime_runner import run_realtime
from canhil.ecu.runner import ControllerSpec, VehicleSpec
from canhil.paper.attacks import DEFAULT_ATTACKS, attack_report, markdown
from canhil.secure.attacks import AttackSpec
from canhil.vehicle.manoeuvres import MANOEUVRES, get_manoeuvre

COMMAND = "attack"
EXIT_AT_ONCE = frozenset({"run"})  # the attacker process: a signal ends it within a second, no teardown
HELP = "attacks on the control loop (injection, replay, flooding, bus-off) with and without SecOC"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    r = sub.add_parser("report", help="run every attack with E2E only and with E2E + SecOC; print the tables",
                       description="Run every attack on the single lane change in virtual time, with E2E only and "
                                   "with E2E + SecOC, each beside the same run without attack: which forged "
                                   "commands the vehicle used, what SecOC rejected, the yaw-rate error caused, "
                                   "the fallback and the loop delay added; and SecOC's cost in bus time.")
    r.add_argument("--bus", action="append", metavar="PRESET", help="bus preset (repeatable; default: ideal, loaded)")
    r.add_argument("--presets", type=Path, metavar="FILE.toml", help="extra bus presets")
    r.add_argument("--attack", action="append", metavar="KIND:T0-T1[:k=v,...]",
                   help="attack (repeatable; default: injection, replay, flood, busoff, each 2-3 s)")
    r.add_argument("--scenario", default="slc", help=f"manoeuvre: {', '.join(MANOEUVRES)} (default: slc)")
    r.add_argument("--law", default="hinf", help=f"packaged controller: {', '.join(LAWS)} (default: hinf)")
    r.add_argument("--secoc", type=Path, metavar="KEYS.toml", help="key file (default: a fresh random key)")
    r.add_argument("--out", type=Path, metavar="FILE.md", help="also write the tables to this file")
    r.add_argument("--json", action="store_true", help="print the results as JSON")

    a = sub.add_parser("run", help="one attack as a process of its own on a python-can bus (e.g. vcan0)",
                       description="An injection, replay or flooding attacker as a process of its own on a python-"
                                   "can bus, beside canhil vehicle and canhil controller (canhil run --attack "
                                   "starts it for you). The bus-off attack needs the emulated bus: run it with "
                                   "canhil sim --attack.")
    a.add_argument("attack", metavar="KIND:T0-T1[:k=v,...]",
                   help="injection, replay or flood (T from the first command it sniffs that steers the car)")
    rt.add_transport(a, lateness_default="none: an attacker only reports how late it ran")
    a.add_argument("--bitrate", type=t.bitrate, default=500_000, metavar="N",
                   help="bit/s the flood's load refers to (default 500000)")
    a.add_argument("--wait", type=t.duration, default=DEFAULT_WAIT_S, metavar="S",
                   help="give up with an error if no command that steers the car is seen within S seconds, "
                        f"counted like T0-T1 in emulated time (default {DEFAULT_WAIT_S:g})")
    ea.add_common(a)
    a.set_defaults(_exit_at_once=True)


def run(args: argparse.Namespace) -> int:
    return _report(args) if args.action == "report" else _run(args)


def _run(args: argparse.Namespace) -> int:
    spec = AttackerSpec(AttackSpec.parse(args.attack), bitrate=args.bitrate, wait_s=args.wait,
                        channel=f"{args.interface} channel {args.channel}")
    summary = run_realtime(spec, args.interface, args.channel, time_scale=args.time_scale, dbc=args.dbc,
                           network=args.network,
                           on_ready=rt.ready_callback(args.ready_file), busy_wait=args.busy_wait,
                           max_lateness_s=args.max_lateness)
    summary.update(interface=args.interface, channel=args.channel)
    ea.emit_summary(summary, args, f"attack {summary['attack']} on {args.channel}: {summary['frames_sent']} "
                                   f"frames sent in {summary['duration_s']:.3g} s")
    return 0


def _report(args: argparse.Namespace) -> int:
    presets = [get_preset(name, args.presets) for name in args.bus or ("ideal", "loaded")]
    attacks = [AttackSpec.parse(a) for a in args.attack or DEFAULT_ATTACKS]
    keys = t.read_key_file(args.secoc, COMMAND) if args.secoc is not None else None
    vehicle = VehicleSpec(scenario=get_manoeuvre(args.scenario), preset=presets[0])
    controller = ControllerSpec(controller=load_controller(default_controller_path(args.law)))
    report = attack_report(vehicle, controller, presets, attacks, key_file=keys)
    text = markdown(report)
    if args.out is not None:
        write_text(args.out, text + "\n", "report")
    if args.json:
        print_json(report)
    else:
        print(text)
    return 0
