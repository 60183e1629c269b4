"""Throughput of ``canhil sweep`` and the cost of its machinery.

1. Runs per second of a study on a LocalCluster of 1 and of 2 workers (cluster start-up and the workers' first
   imports excluded) and their ratio: the scaling.
2. Time per point on 1 worker against the same run in this process: a bare ``simulate`` (what ``canhil sim``
   does) and the point's task itself (the run plus its analysis and measures). The study machinery (Dask
   scheduling, transfer, the row written to disk) should add under 10 % to the task.

The points are the single lane change on ``loaded`` with random restbus phasing, one seed per point, the
packaged hinf-tracking controller (no synthesis). The host's load average is printed with the figures: on a
shared machine they move with it.

Usage: python benchmarks/sweep.py [--points 24]
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

from distributed import Client, LocalCluster

from canhil.bus.presets import get_preset
from canhil.codec.dbc import default_dbc_path
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.study import runner, space
from canhil.study.tasks import run_task
from canhil.vehicle.manoeuvres import get_manoeuvre


def study_points(n: int, offset: int) -> list[dict]:
    return space.grid([space.parse_range(f"seed={offset}:{offset + n - 1}:{n}")], {"phasing": "random"})


def settings() -> runner.Settings:
    return runner.Settings(base_preset=get_preset("loaded").to_dict(), dbc=str(default_dbc_path()))


def in_process(points: list[dict]) -> tuple[float, float]:
    """Seconds per point of a bare simulate() and of the point's task, in this process."""
    import dataclasses

    cf = load_controller(default_controller_path("hinf-tracking"))
    base = get_preset("loaded")
    sim = task = 0.0
    run_task(points[0], None, settings().base_preset, settings().dbc, None)  # warm up imports
    for p in points:
        preset = dataclasses.replace(base, phasing="random", seed=p["seed"])
        t0 = time.perf_counter()
        simulate(VehicleSpec(scenario=get_manoeuvre("slc"), preset=preset, record=True),
                 ControllerSpec(controller=cf))
        t1 = time.perf_counter()
        row = run_task(p, None, settings().base_preset, settings().dbc, None)
        t2 = time.perf_counter()
        assert not row["error"], row["error"]
        sim += t1 - t0
        task += t2 - t1
    return sim / len(points), task / len(points)


def on_cluster(workers: int, points: list[dict]) -> float:
    """Seconds for the whole study on a fresh LocalCluster of ``workers``, after the workers have warmed up."""
    with LocalCluster(n_workers=workers, threads_per_worker=1, host="127.0.0.1", dashboard_address="127.0.0.1:0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client, \
            tempfile.TemporaryDirectory() as tmp:
        warm = [client.submit(run_task, p, None, settings().base_preset, settings().dbc, None, pure=False)
                for p in study_points(workers, 10_000)]
        client.gather(warm)  # each worker imports canhil and runs once
        outcome = runner.run_study(points, client, settings(), Path(tmp), progress=False)
        assert outcome.failed == 0 and outcome.computed == len(points)
        return outcome.wall_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=24)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    sim, task = in_process(study_points(min(args.points, 8), 0))
    one = on_cluster(1, study_points(args.points, 100))
    two = on_cluster(2, study_points(args.points, 200))
    per_point = one / args.points
    print(f"in this process: simulate (canhil sim) {sim:.3f} s per run, the point's task {task:.3f} s")
    print(f"1 worker: {args.points / one:.2f} runs/s ({per_point:.3f} s per point)")
    print(f"2 workers: {args.points / two:.2f} runs/s; scaling 2 vs 1 worker = {one / two:.2f}x")
    print(f"per point on 1 worker against the task in this process: {100 * (per_point / task - 1):+.1f} % "
          f"(goal < 10 %); against a bare canhil sim run: {100 * (per_point / sim - 1):+.1f} %")
    print(f"load average at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
