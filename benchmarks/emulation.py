"""Emulation speed, real-time fidelity and memory of the two-ECU loop.

1. Virtual time: ``canhil sim`` of the 10 s double lane change on ``loaded`` as a fresh process (start-up
   included), as a multiple of real time, against python-can's own ``virtual`` hand-off cost for the same frames
   (required >= 40x, goal >= 100x).
2. Real time: both ECUs on the wall clock (two threads, python-can virtual interface) for the same run; the
   error between the emulated end of frame and the moment the frame reached the transport (p99 required
   <= 1 ms, goal <= 200 us), without and with ``--realtime`` (SCHED_FIFO, locked memory, one CPU per ECU
   thread, a zero CPU wake-up latency request, where the host permits: what it refuses is printed on stderr).
3. Memory: peak resident memory of a virtual-time run of 1 minute and of 1 hour (each in its own process);
   flat memory means the two are close.

``--plant mb`` runs all of it on the multi-body plant (``canhil sim --plant mb``, ``canhil vehicle --plant mb``).

Usage: python benchmarks/emulation.py [--quick] [--plant st|mb] [--minutes 60] [--skip-realtime] [--skip-memory]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import threading
import time

import can
from _report import CANHIL, best_child, compile_bytecode, host_load, row, verdict

from canhil.bus.presets import get_preset
from canhil.clock import RealTimeClock
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.realtime_runner import run_realtime
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.errors import LatenessError
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.plants import parse_plant

SIM_SECONDS = 10.0  # the double lane change
SIM_REQUIRED, SIM_GOAL = 40.0, 100.0  # x real time, wall, including start-up
RT_REQUIRED_S, RT_GOAL_S = 1e-3, 200e-6  # p99 emission error


PLANT = "st"  # --plant


def specs(duration: float | None = None) -> tuple[VehicleSpec, ControllerSpec]:
    vehicle = VehicleSpec(scenario=get_manoeuvre("dlc"), preset=get_preset("loaded"), duration_s=duration,
                          plant=parse_plant(PLANT))
    controller = ControllerSpec(controller=load_controller(default_controller_path("hinf")))
    return vehicle, controller


def virtual_handoff_s(n: int = 20_000) -> float:
    """CPU seconds per frame for python-can's ``virtual`` interface to hand one frame from one Bus to another."""
    a = can.Bus(interface="virtual", channel="canhil-bench-handoff")
    b = can.Bus(interface="virtual", channel="canhil-bench-handoff")
    msg = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
    try:
        best = float("inf")
        for _ in range(3):
            t0 = time.process_time()
            for _ in range(n):
                a.send(msg)
                b.recv(0)
            best = min(best, (time.process_time() - t0) / n)
        return best
    finally:
        a.shutdown()
        b.shutdown()


def virtual_speed(repeats: int) -> None:
    """``canhil sim --scenario dlc --bus loaded`` as a fresh process: wall and CPU time including start-up."""
    cmd = [*CANHIL, "sim", "--scenario", "dlc", "--bus", "loaded", "--plant", PLANT, "--json"]
    wall, cpu, out = best_child(cmd, repeats)
    summary = json.loads(out)
    frames = sum(summary["frames"].values())
    handoff = virtual_handoff_s()
    anchor = SIM_SECONDS / (frames * handoff)
    row(f"canhil sim --scenario dlc --bus loaded --plant {PLANT} (10 s), incl. start-up",
        f"{SIM_SECONDS / wall:.1f}x real time by wall ({wall:.3f} s), {SIM_SECONDS / cpu:.1f}x by CPU ({cpu:.3f} s)",
        f"python-can virtual hand-off {1e6 * handoff:.1f} us/frame x {frames} frames = {anchor:.0f}x real time",
        f">= {SIM_REQUIRED:g}x", f">= {SIM_GOAL:g}x", verdict(SIM_SECONDS / wall, SIM_REQUIRED, SIM_GOAL))


def host_stalls(seconds: float = 1.5) -> str:
    """How often this host stops a busy Python loop for more than 1 ms (the floor under any real-time figure)."""
    gaps = []
    end = time.perf_counter() + seconds
    last = time.perf_counter()
    while last < end:
        now = time.perf_counter()
        if now - last > 0.001:
            gaps.append(now - last)
        last = now
    worst = max(gaps, default=0.0)
    return f"{len(gaps)} stalls > 1 ms in {seconds:.1f} s of a busy loop, longest {1e3 * worst:.1f} ms, " \
           f"{100 * sum(gaps) / seconds:.1f} % of the time"


def realtime_fidelity(busy: bool, duration: float | None, realtime: bool = False) -> None:
    vehicle, controller = specs(duration)
    origin = time.perf_counter_ns() + 300_000_000
    stop = threading.Event()
    out: dict[str, dict] = {}

    def ctl() -> None:
        try:
            out["c"] = run_realtime(controller, "virtual", "canhil-bench", stop=stop,
                                    clock=RealTimeClock(1.0, origin_ns=origin), realtime=realtime)
        except LatenessError as exc:
            out["c_error"] = str(exc)

    mode = ("--realtime, " if realtime else "") + ("busy-waiting" if busy else "sleeping") + f", plant {PLANT}"
    figure = f"real-time emission error (two threads, virtual interface, vehicle {mode})"
    th = threading.Thread(target=ctl)
    th.start()
    try:
        v = run_realtime(vehicle, "virtual", "canhil-bench", stop=threading.Event(),
                         clock=RealTimeClock(1.0, origin_ns=origin, busy=busy), realtime=realtime)
    except LatenessError as exc:  # the host could not keep up: that is the figure
        row(figure, f"stopped: {exc}", "the kernel's timer latency", f"p99 <= {1e6 * RT_REQUIRED_S:.0f} us",
            f"p99 <= {1e6 * RT_GOAL_S:.0f} us", "MISSES the requirement")
        return
    finally:
        stop.set()
        th.join()
    late = v["emit_lateness_s"]
    p99 = late["p99_s"]
    row(figure, f"p50 {1e6 * late['median_s']:.0f} us, p99 {1e6 * p99:.0f} us, max {1e6 * late['max_s']:.0f} us "
        f"over {late['count']} frames", "the kernel's timer latency (host stalls above)",
        f"p99 <= {1e6 * RT_REQUIRED_S:.0f} us", f"p99 <= {1e6 * RT_GOAL_S:.0f} us",
        verdict(p99, RT_REQUIRED_S, RT_GOAL_S, lower_is_better=True))
    d = v["loop_delay_s"]
    print(f"  loop delay median {1e3 * d['median_s']:.2f} ms, max {1e3 * d['max_s']:.2f} ms; "
          f"fallback events {v['fallback_events']}, controller "
          f"{out['c']['fallback_events'] if 'c' in out else out['c_error']}")


def memory_child(seconds: float) -> None:
    vehicle, controller = specs(seconds)
    t0 = time.perf_counter()
    simulate(vehicle, controller)
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"seconds": seconds, "wall_s": time.perf_counter() - t0, "peak_rss_mib": peak_mib}))


def memory(minutes: float) -> None:
    results = []
    for seconds in (60.0, minutes * 60.0):
        p = subprocess.run([sys.executable, __file__, "--plant", PLANT, "--memory-child", str(seconds)],
                           capture_output=True, text=True, check=True)
        results.append(json.loads(p.stdout.strip().splitlines()[-1]))
    one, end = results
    ratio = end["peak_rss_mib"] / one["peak_rss_mib"]
    print(f"memory: peak RSS after 1 min of emulated time {one['peak_rss_mib']:.1f} MiB; after "
          f"{end['seconds'] / 60:.0f} min {end['peak_rss_mib']:.1f} MiB (ratio {ratio:.3f}; "
          f"the long run took {end['wall_s']:.0f} s, {end['seconds'] / end['wall_s']:.1f}x real time)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one run each, 2 s real-time runs, no memory runs (CI)")
    ap.add_argument("--minutes", type=float, default=60.0, help="length of the long memory run (default 60)")
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--plant", choices=("st", "mb"), default="st", help="the plant every run uses (default st)")
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--memory-child", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    global PLANT
    PLANT = args.plant
    if args.memory_child is not None:
        memory_child(args.memory_child)
        return
    print(host_load())
    compile_bytecode()
    virtual_speed(1 if args.quick else 5)
    if not args.skip_realtime:
        sys.setswitchinterval(0.0002)  # two ECU threads share one interpreter lock: hand it over often
        print(f"host: {host_stalls()}")
        duration = 2.0 if args.quick else None
        for realtime in (False, True):
            realtime_fidelity(busy=False, duration=duration, realtime=realtime)
            realtime_fidelity(busy=True, duration=duration, realtime=realtime)
    if not args.skip_memory and not args.quick:
        memory(args.minutes)
    print(host_load())


if __name__ == "__main__":
    main()
