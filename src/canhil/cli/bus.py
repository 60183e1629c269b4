"""``canhil bus``: frame lengths on the wire, response-time analysis of a DBC, restbus simulation."""

from __future__ import annotations

import argparse
from contextlib import closing, nullcontext
from pathlib import Path
from typing import Any

from canhil.bus import canfd
from canhil.bus.canfd import DEFAULT_DATA_BITRATE
from canhil.bus.faults import FaultModel
from canhil.bus.frame import Frame, exact_bits, unstuffed_bits, worst_bits
from canhil.bus.presets import BusPreset
from canhil.bus.restbus import Restbus
from canhil.bus.rta import analyze, specs_from_database
from canhil.bus.session import BusSession
from canhil.bus.tracelog import open_writer
from canhil.bus.units import BitTiming
from canhil.cli import _common as t
from canhil.cli._common import format_table, print_json
from canhil.codec.dbc import load_database
from canhil.codec.messages import Contract
from canhil.codec.network import load_network, open_network
from canhil.ecu.budget import loop_delay_budget
from canhil.errors import InputError

COMMAND = "bus"
MAX_LOAD_WINDOWS = 1_000_000
HELP = "CAN bus timing: frame bits, worst-case response times, emulated restbus traffic"
NO_TEARDOWN = True  # nothing is left to close once the output is out (see canhil.cli.entry)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bus_command", metavar="ACTION", required=True, parser_class=type(parser))

    p = sub.add_parser("frame", help="exact, worst-case and unstuffed bits of frames (candump syntax)",
                       description="Bits on the wire of each frame given in candump syntax: exact (with the stuff "
                                   "bits of its content), worst case (every stuff bit possible) and unstuffed. A "
                                   "CAN FD frame (ID##FLAGS DATA) is given per phase as well: arbitration and data.")
    p.add_argument("frames", nargs="+", metavar="ID#DATA",
                   help="e.g. 044#2A366C2BBA, 1F334455#11, 123#R4; CAN FD 1A1##1DEADBEEF")
    p.add_argument("--json", action="store_true", help="print JSON")

    p = sub.add_parser("analyze", help="worst-case response times of a DBC's periodic and sporadic messages",
                       description="Response-time analysis (Davis, Burns, Bril and Lukkien 2007) of every message of "
                                   "a DBC at a bit rate: worst-case transmission, blocking, busy period and response "
                                   "time against each message's deadline, and the bus utilisation. "
                                   "Periods come from GenMsgCycleTime, or GenMsgMinimumInterval for sporadic "
                                   "messages.")
    _add_bus_arguments(p)
    p.add_argument("--sporadic-ms", type=t.number(0.1, 1e4, unit="ms"), metavar="MS",
                   help="minimum inter-arrival time of messages with neither GenMsgCycleTime nor "
                        "GenMsgMinimumInterval (else they only count as blocking)")
    p.add_argument("--data-bitrate", type=t.bitrate, metavar="N",
                   help="CAN FD data-phase bit rate in bit/s for FD messages that switch bit rate (BRS), at least "
                        f"--bitrate (default {DEFAULT_DATA_BITRATE}, or --bitrate if faster)")
    p.add_argument("--check", action="store_true",
                   help="exit with status 1 unless every deadline is proven met")

    p = sub.add_parser("simulate", help="emulate a DBC's periodic traffic and measure response times",
                       description="Play every periodic message of a DBC as restbus traffic on the emulated bus "
                                   "(bit-exact arbitration, stuffing and error frames) and report the observed "
                                   "response times, losses, bus load and node error states; --trace writes the "
                                   "wire as a log whose timestamps are the emulated end-of-frame times.")
    _add_bus_arguments(p)
    p.add_argument("--duration", type=t.duration, required=True, metavar="S", help="emulated seconds to run")
    p.add_argument("--phasing", choices=("synchronous", "random"), default="synchronous",
                   help="release every message at time 0 (synchronous, the default) or each at a random offset "
                        "within its period")
    p.add_argument("--seed", type=t.seed, default=0, metavar="S",
                   help="seed of the random phasing, payloads and bit errors (default 0)")
    p.add_argument(
        "--payload",
        choices=("random", "zeros", "worst"),
        default="random",
        help="frame content; 'worst' charges the worst-case stuffed length (default: random)",
    )
    p.add_argument("--bit-error-rate", type=t.probability, default=0.0, metavar="P",
                   help="probability that a bit on the wire is corrupted; each hit is an error frame and a "
                        "retransmission (default 0)")
    p.add_argument("--load-window", type=t.window, metavar="S",
                   help="load window (default 1 s, or the duration if shorter)")
    p.add_argument("--trace", type=Path, metavar="FILE.log",
                   help="write the emulated wire as a candump -L log (.asc, .blf, ... by suffix via python-can)")


def _add_bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dbc", type=Path, nargs="?", metavar="DBC",
                   help="DBC, ARXML, KCD or SYM file of the network (default with --network: the map's)")
    p.add_argument("--network", type=Path, metavar="FILE.toml",
                   help="network map: its DBC (unless DBC is given) with the map's periods, and the loop's "
                        "worst-case delay over its control messages")
    p.add_argument("--bitrate", type=t.bitrate, required=True, metavar="N", help="bit rate in bit/s")
    p.add_argument("--jitter-us", type=t.jitter_us, default=0.0, metavar="J",
                   help="queuing jitter of every message in µs (default 0)")
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    return {"frame": _frame, "analyze": _analyze, "simulate": _simulate}[args.bus_command](args)


def _frame(args: argparse.Namespace) -> int:
    rows = []
    for text in args.frames:
        if "##" in text:  # CAN FD: bits of both phases together, and each phase (arbitration, data)
            f = canfd.FdFrame.parse(text)
            n = len(f.data)
            phases = {"exact": canfd.phase_bits(f), "worst": canfd.worst_phase_bits(f.extended, n, f.brs),
                      "unstuffed": canfd.unstuffed_phase_bits(f.extended, n, f.brs)}
            row: dict[str, Any] = {"frame": f.candump(), **{f"{k}_bits": sum(v) for k, v in phases.items()},
                                   "phases": {k: list(v) for k, v in phases.items()}}
        else:
            f = Frame.parse(text)
            row = {"frame": f.candump(), "exact_bits": exact_bits(f), "worst_bits": worst_bits(f),
                   "unstuffed_bits": unstuffed_bits(f)}
        rows.append(row)
    if args.json:
        print_json({"frames": rows})
    else:
        print(format_table(rows, ["frame", "exact_bits", "worst_bits", "unstuffed_bits"]))
    return 0


def _network(args: argparse.Namespace, *, cantools: bool) -> tuple[Any, Contract | None]:
    """The DBC to analyse or play (with a map: the map's, its periods applied, and the map's contract)."""
    if args.network is None:
        if args.dbc is None:
            raise InputError("give the DBC of the network, or --network FILE.toml")
        return (load_database(args.dbc) if cantools else load_network(args.dbc)), None
    db, contract = open_network(args.network, args.dbc, cantools=cantools)
    args.dbc = contract.roles.dbc
    return db, contract


def _analyze(args: argparse.Namespace) -> int:
    db, contract = _network(args, cantools=True)
    sporadic_s = None if args.sporadic_ms is None else args.sporadic_ms / 1000
    specs = specs_from_database(db, jitter_s=args.jitter_us * 1e-6, sporadic_s=sporadic_s)
    if not specs:
        raise InputError(f"{args.dbc}: the DBC defines no messages: nothing to analyse")
    if not any(s.period_s is not None for s in specs):  # only without --sporadic-ms: it bounds every message
        count = f"{len(specs)} message" + ("s" if len(specs) > 1 else "")
        raise InputError(f"{args.dbc}: {count}, none with a cycle time (GenMsgCycleTime) or a minimum "
                         "inter-arrival time (GenMsgMinimumInterval): nothing to analyse; give --sporadic-ms")
    data_bitrate = args.data_bitrate or max(DEFAULT_DATA_BITRATE, args.bitrate)
    if data_bitrate < args.bitrate:
        raise InputError(f"--data-bitrate {data_bitrate} is below --bitrate {args.bitrate}: the CAN FD data "
                         "phase is never slower")
    report = analyze(specs, args.bitrate, data_bitrate)
    rows = [
        {
            "name": r.name,
            "frame_id": r.frame_id,
            "extended": r.extended,
            "dlc": r.dlc,
            "analysed_as": r.kind,
            "cycle_ms": float(r.cycle_ms),
            "worst_bits": r.worst_bits,
            "wcrt_s": None if r.wcrt_s is None else float(r.wcrt_s),
            "deadline_s": float(r.deadline_s),
            "blocking_s": float(r.blocking_s),
            "busy_period_s": None if r.busy_period_s is None else float(r.busy_period_s),
            "instances": r.instances,
            "schedulable": r.schedulable,
            "assumes_no_interference_from": list(r.assumes_no_interference_from),
        }
        for r in report.results
    ]
    verdict = {True: "yes", False: "NO", None: "unknown"}[report.schedulable]
    loop = None
    if contract is not None:  # the loop's worst case over this bus, as canhil sim bounds it
        preset = BusPreset(name=Path(args.dbc).stem, bitrate=args.bitrate, data_bitrate=data_bitrate, restbus=True,
                           phasing="synchronous", jitter_us=args.jitter_us)
        loop = loop_delay_budget(db, contract, preset, sensor_period_s=None, controller_period_s=None,
                                 event_triggered=False)
    if args.json:
        out = {
            "bitrate": args.bitrate,
            "data_bitrate": data_bitrate,
            "utilization": float(report.utilization),
            "bounded": report.bounded,
            "schedulable": report.schedulable,
            "messages": rows,
            "blocking_only": list(report.blocking_only),
        }
        if loop is not None:
            out["network"] = contract.roles.describe()
            out["loop_delay_budget"] = loop.to_dict()
        print_json(out)
    else:
        table = [
            dict(
                r,
                frame_id=f"0x{r['frame_id']:X}",
                wcrt_s="unbounded" if r["wcrt_s"] is None else r["wcrt_s"],
                schedulable={True: "yes", False: "NO", None: "lower bound"}[r["schedulable"]],
            )
            for r in rows
        ]
        columns = ["name", "frame_id", "extended", "dlc", "analysed_as", "cycle_ms", "worst_bits", "wcrt_s",
                   "deadline_s", "schedulable"]
        print(format_table(table, columns))
        print(f"utilization {float(report.utilization):.4f} at {args.bitrate} bit/s; schedulable: {verdict}")
        if not report.bounded:
            print("utilization >= 1: the bus is overloaded and response times are unbounded")
        if report.blocking_only:
            print(f"blocking only (no cycle time or minimum inter-arrival; give --sporadic-ms to bound them): "
                  f"{', '.join(report.blocking_only)}")
        if report.schedulable is None:
            print("unknown: messages below a blocking-only message have lower bounds only (cycle_ms is the period "
                  "or minimum inter-arrival time)")
        if loop is not None:
            print(f"loop ({', '.join(contract.names)}): {loop.describe()}")
    return 1 if args.check and report.schedulable is not True else 0


def _simulate(args: argparse.Namespace) -> int:
    if args.load_window is None:
        args.load_window = min(1.0, args.duration)
    if args.load_window > args.duration:
        raise InputError(f"--load-window {args.load_window:g} s is longer than --duration {args.duration:g} s")
    if args.duration / args.load_window > MAX_LOAD_WINDOWS:  # the summary lists the load of every window
        raise InputError(f"--load-window {args.load_window:g} s makes more than {MAX_LOAD_WINDOWS} windows over "
                         f"--duration {args.duration:g} s")
    db, _ = _network(args, cantools=False)  # the messages and cycle times, from the on-disk cache: no cantools
    timing = BitTiming(args.bitrate)
    restbus = Restbus.from_database(
        db, timing, phasing=args.phasing, seed=args.seed, jitter_s=args.jitter_us * 1e-6,
        payload=args.payload)
    faults = FaultModel(args.bit_error_rate, seed=args.seed) if args.bit_error_rate else None
    bus = BusSession(timing, restbus=restbus, faults=faults, load_window_s=args.load_window)
    until = timing.bits_at(args.duration)
    with closing(open_writer(args.trace, channel="can0")) if args.trace is not None else nullcontext() as trace:
        if trace is not None:
            bus.add_observer(trace)
        for _ in bus.run(until):
            pass
    summary = {
        "bitrate": args.bitrate,
        "phasing": args.phasing,
        "seed": args.seed,
        "payload": args.payload,
        "bit_error_rate": args.bit_error_rate,
        **bus.summary(until),
    }
    summary["nodes"] = bus.node_states()
    summary["backlog"] = bus.engine.backlog  # frames still queued at the end: > 0 and growing means overload
    if args.json:
        print_json(summary)
    else:
        print(format_table(summary["messages"], ["name", "count", "min_s", "mean_s", "p99_s", "max_s", "lost"]))
        load, fps = summary["bus_load"], summary["frames_per_s"]
        print(
            f"bus load mean {100 * load['mean']:.2f} %, peak {100 * load['peak']:.2f} % "
            f"({load['window_s']:g} s windows); frames/s: data {fps['data']:.1f}, remote {fps['remote']:.1f}, "
            f"error {fps['error']:.1f}"
        )
        states = [
            f"{n['name']} {n['state']} (TEC {n['tec']})" for n in summary["nodes"] if n["state"] != "error-active"
        ]
        if states:
            print("nodes not error-active: " + ", ".join(states))
        if summary["backlog"]:
            print(f"{summary['backlog']} frames still queued at the end of the run")
    return 0
