"""Throughput of ``canhil sweep`` and the cost of its machinery.

1. The study's cost per point against the same points run directly in this process: a bare ``simulate`` (what
   ``canhil sim`` does) and the point's task itself (the run plus its analysis and measures). Measured in CPU
   seconds (the worker processes', asked through ``client.run``, plus this process's, which holds the scheduler,
   the nannies and the client), since on a shared host wall time mostly measures the other jobs; the wall-time
   ratio is printed beside it. Required: the study adds under 10 % (ratio ≤ 1.10); goal: under 5 %.
2. Runs per second on 1 and on 2 workers (cluster start-up and the workers' first imports excluded) and their
   ratio, the scaling. Required 1.5x, goal 1.8x on two cores — reachable only when the host has them free.

The points are the single lane change on ``loaded`` with random restbus phasing, one seed per point, the
packaged hinf-tracking controller (no synthesis), at a 5 ms controller period (so that every point needs the
real-loop margin at a period the file was not verified at: the worker-side cache must absorb it).

Usage: python benchmarks/sweep.py [--quick] [--points N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from _report import host_load, row, verdict
from distributed import Client

from canhil.bus.presets import get_preset
from canhil.codec.dbc import default_dbc_path
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.study import runner, space
from canhil.study.cluster import client_for
from canhil.study.tasks import run_task
from canhil.vehicle.manoeuvres import get_manoeuvre

LAW = "hinf-tracking"
PERIOD_S = 0.005
OVERHEAD_REQUIRED, OVERHEAD_GOAL = 1.10, 1.05  # study time per point / direct time per point
SCALING_REQUIRED, SCALING_GOAL = 1.5, 1.8  # 2 workers against 1


def study_points(n: int, offset: int) -> list[dict]:
    return space.grid([space.parse_range(f"seed={offset}:{offset + n - 1}:{n}")],
                      {"phasing": "random", "law": LAW, "controller_period_s": PERIOD_S})


def settings() -> runner.Settings:
    return runner.Settings(base_preset=get_preset("loaded").to_dict(), dbc=str(default_dbc_path()))


def direct(points: list[dict]) -> tuple[float, float, float]:
    """(wall s of a bare simulate(), wall s and CPU s of the point's task) per point, run in this process."""
    cf = load_controller(default_controller_path(LAW))
    base = get_preset("loaded")
    sim = task = cpu = 0.0
    for p in points:
        preset = base.replace(phasing="random", seed=p["seed"])
        t0 = time.perf_counter()
        simulate(VehicleSpec(scenario=get_manoeuvre("slc"), preset=preset, record=True),
                 ControllerSpec(controller=cf, period_s=PERIOD_S))
        t1, c1 = time.perf_counter(), time.process_time()
        r = run_task(p, None, settings().base_preset, settings().dbc, None)
        t2, c2 = time.perf_counter(), time.process_time()
        assert not r["error"], r["error"]
        sim += t1 - t0
        task += t2 - t1
        cpu += c2 - c1
    n = len(points)
    return sim / n, task / n, cpu / n


def _workers_cpu(client: Client) -> float:
    return sum(client.run(time.process_time).values())


def on_cluster(workers: int, points: list[dict]) -> tuple[float, float]:
    """(wall s, CPU s of workers and this process) of the whole study on a fresh LocalCluster of ``workers``,
    after the workers have warmed up."""
    with client_for(None, workers) as client, tempfile.TemporaryDirectory() as tmp:  # the cluster canhil sweep makes
        warm = [client.submit(run_task, p, None, settings().base_preset, settings().dbc, None, pure=False)
                for p in study_points(workers, 10_000)]
        client.gather(warm)  # each worker imports canhil and fills its caches once
        cpu0, own0 = _workers_cpu(client), time.process_time()
        outcome = runner.run_study(points, client, settings(), Path(tmp), progress=False)
        cpu = _workers_cpu(client) - cpu0 + time.process_time() - own0
        assert outcome.failed == 0 and outcome.computed == len(points)
        return outcome.wall_s, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=16, help="points of each study (default 16)")
    ap.add_argument("--quick", action="store_true", help="6 points: a smoke run, not a measurement")
    args = ap.parse_args()
    n = 6 if args.quick else args.points
    print(host_load(), "(at start)")
    points = study_points(n, 100)
    run_task(points[0], None, settings().base_preset, settings().dbc, None)  # imports and caches, as a worker
    sim_a, task_a, cpu_a = direct(points[: n // 2])
    one, one_cpu = on_cluster(1, points)
    sim_b, task_b, cpu_b = direct(points[n // 2:])
    sim, task, cpu = (sim_a + sim_b) / 2, (task_a + task_b) / 2, (cpu_a + cpu_b) / 2
    two, two_cpu = on_cluster(2, study_points(n, 200))
    print(f"direct, in this process: simulate (canhil sim) {sim:.3f} s per run; the point's task {task:.3f} s "
          f"wall, {cpu:.3f} s CPU")
    print(f"study on 1 worker: {one / n:.3f} s wall and {one_cpu / n:.3f} s CPU per point ({n / one:.2f} runs/s); "
          f"on 2 workers {n / two:.2f} runs/s, {two_cpu / n:.3f} s CPU per point")
    print(f"cores the study obtained from the host (CPU s / wall s): {one_cpu / one:.2f} on 1 worker, "
          f"{two_cpu / two:.2f} on 2 workers (scaling needs the second core free)")
    ratio = one_cpu / n / cpu
    row("study overhead, CPU per point (1 worker vs the same tasks run directly)", f"{ratio:.3f}x",
        f"{cpu:.3f} s CPU per task", f"<= {OVERHEAD_REQUIRED:.2f}x", f"<= {OVERHEAD_GOAL:.2f}x",
        verdict(ratio, OVERHEAD_REQUIRED, OVERHEAD_GOAL, lower_is_better=True))
    wall = one / n / task
    row("study overhead, wall per point (moves with the host's load)", f"{wall:.3f}x", f"{task:.3f} s per task",
        f"<= {OVERHEAD_REQUIRED:.2f}x", f"<= {OVERHEAD_GOAL:.2f}x",
        verdict(wall, OVERHEAD_REQUIRED, OVERHEAD_GOAL, lower_is_better=True))
    vs_sim = one / n / sim
    row("study point vs a bare canhil sim run, wall", f"{vs_sim:.3f}x", f"{sim:.3f} s per run",
        f"<= {OVERHEAD_REQUIRED:.2f}x", f"<= {OVERHEAD_GOAL:.2f}x",
        verdict(vs_sim, OVERHEAD_REQUIRED, OVERHEAD_GOAL, lower_is_better=True))
    scaling = one / two
    row("scaling, 2 workers vs 1", f"{scaling:.2f}x", f"{n / one:.2f} runs/s on 1 worker",
        f">= {SCALING_REQUIRED:.1f}x", f">= {SCALING_GOAL:.1f}x", verdict(scaling, SCALING_REQUIRED, SCALING_GOAL))
    print(host_load(), "(at end)")


if __name__ == "__main__":
    main()
