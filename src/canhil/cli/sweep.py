"""``canhil sweep``: a design study over a grid or a random sample of parameters, on Dask distributed."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from canhil.bus.presets import get_preset
from canhil.cli import _common as t
from canhil.cli import _ecu_args as ea
from canhil.codec.network import open_network
from canhil.study import plots, runner, space, stats
from canhil.study.cluster import client_for

COMMAND = "sweep"
HELP = "design study: a grid or random sample of bus, controller and vehicle parameters, run on Dask"
DESCRIPTION = (
    "Each point is a deterministic virtual-time run (plus a synthesis when the point sets tau_s, cached by its "
    "inputs). --param NAME=v1,v2 lists values, NAME=lo:hi:n spaces n values (grid), NAME=lo:hi is a uniform "
    "range (with --samples). Parameters: bitrate, phasing, seed, load_scale, controller_period_s, "
    "sensor_period_s, tau_s, mu, vx, lam, manoeuvre, law, plant (st, mb, mb:SET). Writes results.csv (one row "
    "per run, every input and metric a column, with the run length, base preset and DBC digest; a row is "
    "certified only when the loop closed in its run), summary.json (with the Monte-Carlo fractions and Wilson "
    "95 % intervals) and figures. "
    "Runs on a LocalCluster of --workers processes, or on an existing cluster with --scheduler. --resume reuses "
    "the finished rows of the same study and refuses a folder whose study had another --duration, base preset "
    "(--bus, --presets), DBC content or canhil release."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--param", action="append", default=[], metavar="NAME=SPEC", help="a parameter to vary")
    p.add_argument("--samples", type=t.samples, metavar="N", help="random sample of N points (Monte Carlo)")
    p.add_argument("--seed", type=t.seed, default=0, metavar="S", help="seed of the random sample (default 0)")
    p.add_argument("--bus", default="loaded", metavar="PRESET", help="base bus preset (default: loaded)")
    p.add_argument("--presets", type=Path, metavar="FILE.toml", help="extra bus presets")
    ea.add_network(p)
    p.add_argument("--duration", type=t.duration, metavar="S", help="run length (default: the manoeuvre's)")
    p.add_argument("--workers", type=t.jobs, default=2, metavar="N", help="LocalCluster workers (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use this Dask scheduler (tcp://host:port)")
    p.add_argument("--out", type=Path, default=Path("canhil-sweep"), metavar="DIR",
                   help="output folder (default: ./canhil-sweep)")
    p.add_argument("--resume", action="store_true",
                   help="reuse the rows of points already finished in --out (the same --duration, --bus and DBC)")
    p.add_argument("--json", action="store_true", help="print summary.json")


def points_from(args: argparse.Namespace) -> tuple[list, dict]:
    ranges = [space.parse_range(text) for text in args.param]
    base = get_preset(args.bus, args.presets)
    defaults = {"bitrate": base.bitrate, "phasing": base.phasing, "seed": base.seed, "load_scale": base.load_scale}
    if args.samples is not None:
        points = space.sample(ranges, args.samples, args.seed, defaults)
    else:
        points = space.grid(ranges, defaults)
    return points, base.to_dict()


def run(args: argparse.Namespace) -> int:
    points, base = points_from(args)
    _, contract = open_network(args.network, args.dbc)  # the map checked before any point is sent out
    network = None if args.network is None else str(args.network.resolve())
    settings = runner.Settings(base_preset=base, dbc=str(contract.roles.dbc.resolve()), duration_s=args.duration,
                               network=network)
    runner.check_start(args.out, settings, resume=args.resume)  # before a cluster starts for nothing
    with client_for(args.scheduler, args.workers) as client:
        where = args.scheduler or f"a LocalCluster of {args.workers} workers"
        print(f"canhil sweep: {len(points)} points on {where}", file=sys.stderr)
        outcome = runner.run_study(points, client, settings, args.out, resume=args.resume)
    runner.write_csv(outcome.rows, args.out / "results.csv")
    figures = plots.figures(outcome.rows, args.out / "figures")
    summary = {"points": len(points), "computed": outcome.computed, "reused": outcome.reused,
               "failed": outcome.failed, "designs": outcome.designs, "wall_s": outcome.wall_s,
               "cluster": where, "mode": "random sample" if args.samples else "grid",
               "seed": args.seed if args.samples else None, "params": args.param, "inputs": settings.inputs(),
               "monte_carlo": stats.monte_carlo(outcome.rows), "figures": [f.name for f in figures]}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    mc = summary["monte_carlo"]["closed_within_and_not_oscillating"]
    frac = "n/a" if mc["fraction"] is None else f"{mc['count']}/{mc['of']} = {mc['fraction']:.3f} " \
        f"(Wilson 95 % [{mc['wilson95'][0]:.3f}, {mc['wilson95'][1]:.3f}])"
    closed = summary["monte_carlo"]["loop_closed"]
    dead = "" if closed["count"] == closed["of"] else f"; the loop did not close in {closed['of'] - closed['count']}"
    print(f"{len(points)} points: {outcome.computed} run, {outcome.reused} reused, {outcome.failed} failed, "
          f"in {outcome.wall_s:.1f} s{dead}; loop closed, within |Fyf| limits and not oscillating: {frac}; "
          f"table {args.out / 'results.csv'}")
    return 0
