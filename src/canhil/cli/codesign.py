"""``canhil codesign``: for this bus, these priorities and task periods, which controller is certified, how
well does it track, and what would have to change on the network?"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from canhil.bus.presets import BusPreset, get_preset
from canhil.cli import _common as t
from canhil.cli._common import print_json
from canhil.codec.dbc import default_dbc_path
from canhil.codec.roles import load_map
from canhil.codesign import report
from canhil.codesign.flow import codesign
from canhil.codesign.network import Network
from canhil.control.law import LAWS  # light: the runtime module
from canhil.errors import InputError
from canhil.vehicle.plants import parse_plant

COMMAND = "codesign"
HELP = "design a controller for a bus's worst-case loop delay, verify and run it, or propose network changes"
DESCRIPTION = (
    "Response-time analysis of the sensor and command frames gives the worst-case loop delay (sensor frame, "
    "sampling and task phase, command frame) and the hold of the controller period; the law is synthesised for "
    "tau = safety x (loop delay + hold) and certified when its real-loop margin (the linearised loop the ECUs "
    "run: plant, actuator, law and inner loop at the period, stale data and hold) covers the worst-case loop "
    "delay plus half a period, as canhil sim checks at load; then it is run through the manoeuvres on that bus "
    "in virtual time, with the ECUs' timeouts set from the sensor and command periods (3 periods, at least 30 "
    "and 50 ms), and it is certified only if the loop closes in every run (commands applied, no fallback) and "
    "every measured loop delay stays within the worst case. When the gain does not cover the worst case, the "
    "network changes that certify it are searched (bit rate, controller period, event-triggered control, "
    "Audsley's priority assignment over every message), each re-analysed, designed for and judged the same way, "
    "and offered only if every message of the changed bus still meets its deadline. Writes codesign.md, "
    "codesign.json, controller.json, figures and, for new identifiers, priorities.dbc. "
    "Exit status 0 when a design is certified, 3 when it is not (the verdict of codesign.json and codesign.md)."
)


def _frame_id(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an identifier: {text!r} (e.g. 0x1A0 or 416)") from None
    if not 0 <= value < 1 << 29:
        raise argparse.ArgumentTypeError(f"identifier out of range: {text!r}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--bus", metavar="PRESET", help="bus preset (default: loaded)")
    g.add_argument("--dbc", type=Path, metavar="FILE",
                   help="a DBC holding the control messages; every other periodic message is the restbus")
    p.add_argument("--network", type=Path, metavar="FILE.toml",
                   help="network map: its DBC (unless --dbc) holds the control messages and the restbus; with "
                        "--bitrate, or the bit rate and traffic of --bus")
    p.add_argument("--bitrate", type=t.bitrate, metavar="N", help="bit rate (required with --dbc)")
    p.add_argument("--presets", type=Path, metavar="FILE.toml", help="extra bus presets")
    p.add_argument("--sensor-id", type=_frame_id, metavar="ID", help="identifier of the sensor message (VDM_Sensors)")
    p.add_argument("--command-id", type=_frame_id, metavar="ID",
                   help="identifier of the command message (LCC_Command)")
    p.add_argument("--sensor-period", type=t.period, metavar="S",
                   help="sensor period (default: DBC); the controller's data timeout is 3 of them, at least 30 ms")
    p.add_argument("--controller-period", type=t.period, metavar="S",
                   help="controller task period (default: DBC)")
    p.add_argument("--event-triggered", action="store_true", help="the controller computes on each sensor frame")
    p.add_argument("--law", choices=LAWS, default="hinf", help="control law (default: hinf)")
    p.add_argument("--safety", type=t.safety, default=1.1, metavar="F",
                   help="tau = F x worst-case delay, 1 <= F <= 10 (default 1.1)")
    p.add_argument("--scenario", action="append", metavar="NAME", help="manoeuvre (repeatable; default: slc, dlc)")
    t.add_plant(p, "the plant the manoeuvres run on (the design stays the single-track model's)")
    p.add_argument("--out", type=Path, default=Path("canhil-codesign"), metavar="DIR",
                   help="output folder (default: ./canhil-codesign)")
    p.add_argument("--json", action="store_true", help="print codesign.json")


def network(args: argparse.Namespace):  # -> canhil.codesign.network.Network
    roles = load_map(args.network, dbc=args.dbc) if args.network is not None else None
    if args.dbc is not None or (roles is not None and args.bus is None):
        if args.bitrate is None:
            raise InputError(f"{'--dbc' if args.dbc is not None else '--network'} needs --bitrate (or --bus PRESET)")
        dbc = args.dbc if args.dbc is not None else roles.dbc
        preset = BusPreset(name=Path(dbc).stem, bitrate=args.bitrate, restbus=True, phasing="synchronous", seed=1)
    else:
        preset = get_preset(args.bus or "loaded", args.presets)
        if args.bitrate is not None:
            preset = preset.with_bitrate(args.bitrate)
        dbc = roles.dbc if roles is not None else default_dbc_path()
    net = Network.load(dbc, preset, roles=roles, sensor_period_s=args.sensor_period,
                       controller_period_s=args.controller_period, event_triggered=args.event_triggered)
    ids = {name: value for name, value in ((net.contract.sensors.name, args.sensor_id),
                                           (net.contract.command.name, args.command_id)) if value is not None}
    if ids:
        args.out.mkdir(parents=True, exist_ok=True)
        net = net.with_ids(ids).write_dbc(args.out / "network.dbc")
    return net


def run(args: argparse.Namespace) -> int:
    plant = parse_plant(args.plant, args.plant_map)
    net = network(args)
    result = codesign(net, law=args.law, safety=args.safety, manoeuvres=tuple(args.scenario or ("slc", "dlc")),
                      say=lambda text: print(f"canhil codesign: {text}", file=sys.stderr), plant=plant)
    files = report.write(result, args.out)
    if args.json:
        print_json(result.to_dict())
    else:
        print(f"verdict: {result.verdict} ({args.law} on {net.describe()}); report {files[0]}")
    return 0 if result.verdict == "certified" else 3
