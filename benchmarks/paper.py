"""Wall time of ``canhil paper`` (the full set, or ``--quick``) against its goal: the full set in under 2 minutes.

Prints the wall time and its ratio to the goal, where the time went (runs including the wheel-reading
designs, figures, report), the sum of the runs' own times and the parallel efficiency of the pool.
Run: python benchmarks/paper.py [--quick] [--jobs N]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _report import host_load

from canhil.paper.experiment import PaperConfig, default_jobs
from canhil.paper.run import run_paper

GOAL_S = {False: 120.0, True: 15.0}  # full set: < 2 min (the issue); --quick: "finishes in seconds"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--jobs", type=int, default=default_jobs())
    args = parser.parse_args()
    print(host_load())
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        cfg = PaperConfig.quick_run(out, jobs=args.jobs) if args.quick else PaperConfig(out=out, jobs=args.jobs)
        o = run_paper(cfg, progress=False)
    goal = GOAL_S[args.quick]
    run_sum = sum(r.seconds for r in o.results)
    slowest = max(o.results, key=lambda r: r.seconds)
    print(f"canhil paper {'--quick' if args.quick else '(full set)'}, {len(o.results)} runs, {args.jobs} jobs")
    print(f"  wall time            {o.wall_s:7.1f} s   goal < {goal:.0f} s   ratio {o.wall_s / goal:.2f}")
    for phase, seconds in o.phase_s.items():
        print(f"  {phase:<20} {seconds:7.1f} s")
    print(f"  sum of run times     {run_sum:7.1f} s   ({run_sum / len(o.results):.2f} s per run, slowest "
          f"{slowest.seconds:.2f} s: {slowest.key.id})")
    efficiency = run_sum / (o.phase_s["runs"] * args.jobs)
    print(f"  pool efficiency      {efficiency:7.2f}     (run time / (runs phase x jobs))")
    print(f"  figures              {len(o.figures):7d}     ({o.phase_s['figures'] / len(o.figures):.2f} s each)")


if __name__ == "__main__":
    main()
