"""``canhil paper``: the paper's experiment end to end (figures, metrics.json, results.md, traces)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from canhil.cli import _common as t
from canhil.cli import _ecu_args as ea
from canhil.cli._common import format_table, print_json
from canhil.paper.experiment import PaperConfig, default_jobs
from canhil.paper.run import run_paper
from canhil.vehicle.plants import ST, parse_plant

COMMAND = "paper"
HELP = "run the paper's experiment over the emulated bus: figures, metrics.json, results.md and traces"
DESCRIPTION = (
    "Run both manoeuvres x {Controller 1 (H-infinity SOF), Controller 2 as the paper tuned it, the Bryson LQR, "
    "Controller 1 for tracking (hinf-tracking)} x {ideal, loaded} x {axle, wheel reading of u1max}, each in virtual "
    "time over the DBC-encoded emulated bus, and write the paper's Figures 2-15 (a folder per reading of u1max), "
    "the loop-delay histograms, metrics.json, results.md (the paper's claims checked against this run, every "
    "error beside the tracking floor) and every run's candump trace. --quick: the single lane change with "
    "Controllers 1 and 2 on both networks and the axle reading (Figures 2-8), in seconds. --plant mb: every run "
    "also on the CommonRoad multi-body plant, a car the design never saw, and every claim and real-loop margin "
    "beside the single-track plant's (docs/plants.md)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("canhil-paper"), metavar="DIR",
                   help="output folder (default: ./canhil-paper)")
    p.add_argument("--quick", action="store_true",
                   help="short version: slc, Controllers 1 and 2, ideal and loaded, axle reading")
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help="manoeuvre to run (repeatable; default: slc and dlc)")
    p.add_argument("--law", action="append", metavar="LAW",
                   help="controller law to compare (repeatable; default: every comparison law)")
    p.add_argument("--bus", action="append", metavar="PRESET", help="network (repeatable; default: ideal, loaded)")
    p.add_argument("--reading", action="append", choices=("axle", "wheel"),
                   help="reading of u1max (repeatable; default: both)")
    p.add_argument("--plant", action="append", metavar="KIND",
                   help="also run every claim on this plant (repeatable): mb (the CommonRoad multi-body model of "
                        "the paper's car) or mb:SET; the single-track plant always runs (an FMU plant has no margin "
                        "or floor the report can judge: see docs/plants.md)")
    p.add_argument("--presets", type=Path, metavar="FILE.toml", help="extra bus presets")
    ea.add_network(p)
    p.add_argument("--jobs", type=t.jobs, metavar="N", help="worker processes (default: up to 2)")
    p.add_argument("--json", action="store_true", help="print the outcome as JSON")


def config_from(args: argparse.Namespace) -> PaperConfig:
    base = PaperConfig.quick_run(args.out) if args.quick else PaperConfig(out=args.out)
    changes: dict[str, Any] = {"presets": args.presets, "dbc": args.dbc, "network": args.network,
                               "jobs": args.jobs or default_jobs()}
    for field, value in (("manoeuvres", args.scenario), ("laws", args.law), ("networks", args.bus),
                         ("readings", args.reading)):
        if value:
            changes[field] = tuple(dict.fromkeys(value))
    if args.plant:
        changes["plants"] = tuple(dict.fromkeys([ST, *(parse_plant(text) for text in args.plant)]))
    return dataclasses.replace(base, **changes)


def run(args: argparse.Namespace) -> int:
    outcome = run_paper(config_from(args))
    for text in outcome.warnings():
        print(f"canhil paper: warning: {text}", file=sys.stderr)
    if args.json:
        print_json(_json_outcome(outcome))
    else:
        print(_text(outcome))
    return 0


def _json_outcome(o: Any) -> dict[str, Any]:
    doc = o.document
    root = o.config.out
    return {"out": str(root), "results": str(root / "results.md"), "metrics": str(root / "metrics.json"),
            "figures": [str(p) for p in o.figures], "runs": len(doc["runs"]), "networks": doc["networks"],
            "claims": doc["claims"], "wall_time_s": doc["wall_time_s"]}


def _text(o: Any) -> str:
    root = o.config.out
    doc = o.document
    tau = o.tau_max
    net_rows = []
    for net, budget in o.budgets.items():
        observed = doc["networks"][net]["observed"]["max_s"]
        net_rows.append({
            "network": net,
            "worst case (ms)": f"{1e3 * budget.total_s:.3f}" if budget.bounded else "unbounded",
            "observed max (ms)": "-" if observed is None else f"{1e3 * observed:.3f}",
            "tau_max (ms)": f"{1e3 * tau:.1f}",
            "bus can exceed tau_max": "yes" if budget.exceeds(tau) else "no",
        })
    lines = [f"canhil paper: {len(doc['runs'])} runs in {doc['wall_time_s']:.1f} s", "",
             format_table(net_rows, list(net_rows[0])), ""]
    lines += [f"  {net}: {b.describe()}" for net, b in o.budgets.items()]
    plants = doc["config"]["plants"]
    if len(plants) == 1:
        claim_rows = [{"claim": c.id, "reading": c.reading, "verdict": c.verdict} for c in o.claims]
    else:  # side by side
        by = {(c.id, c.reading, c.plant): c.verdict for c in o.claims}
        claim_rows = [{"claim": c.id, "reading": c.reading, **{p: by.get((c.id, c.reading, p), "") for p in plants}}
                      for c in o.claims if c.plant == "st"]
    lines += ["", format_table(claim_rows, list(claim_rows[0]) if claim_rows else ["claim"]), ""]
    lines += [f"figures: {root / 'figures'} ({len(o.figures)} PNG: {_figure_list(o.figures, root / 'figures')})",
              f"results: {root / 'results.md'}, {root / 'metrics.json'}; traces: {root / 'traces'}"]
    return "\n".join(lines)


def _figure_list(figures: list[Path], root: Path) -> str:
    """What the figures folder holds: "axle/ (the paper's Figures 2-8), loop_delay_histogram.png"."""
    numbers: dict[str, list[int]] = {}
    loose = []
    for path in figures:
        folder = path.parent.relative_to(root).as_posix()
        if folder != "." and path.name.startswith("fig") and path.name[3:5].isdigit():
            numbers.setdefault(folder, []).append(int(path.name[3:5]))
        else:
            loose.append(path.relative_to(root).as_posix())
    parts = [f"{folder}/ (the paper's Figures {min(n)}-{max(n)})" for folder, n in numbers.items()]
    return ", ".join(parts + loose)
