"""What the live view costs the loop, measured side by side with and without a connected browser.

1. Virtual time: the 10 s double lane change on ``loaded`` simulated unpaced (``--view-speed 0``), as emulated
   seconds per wall second, without a view and with the view's tap, its server and a browser polling the page
   (required: within 5 % of the run without; goal: within 2 %). Runs alternate, best of each.
2. Real time: both ECUs on the wall clock (two threads, python-can virtual interface), the vehicle ECU's event
   lateness p99 and its emission error p99, without and with the view and a browser (required: the p99 with
   the view at most the p99 without plus 0.2 ms, the noise of this figure between two plain runs here).
3. Memory: peak resident memory of the loop's process and of the view's server after 1 minute and after
   ``--minutes`` of emulated time, unpaced, with the page polled (flat memory means the two are close).

The browser is Debian's chromium driven by Playwright when both are there; otherwise a second process that
polls the page's endpoints at the page's rates (said in the output).

Usage: python benchmarks/view.py [--quick] [--minutes 60] [--repeats 5]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import shutil
import subprocess
import sys
import threading
import time

from _report import host_load, row, verdict

from canhil.bus.presets import get_preset
from canhil.clock import RealTimeClock
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.realtime_runner import run_realtime
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.errors import LatenessError
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.view.link import ViewServer
from canhil.view.tap import ViewTap

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
POLLER = """
import sys, time, urllib.request
url = sys.argv[1]
while True:
    for path in ("api/series?since=-1&delays_since=-1", "api/state", "api/summary"):
        try:
            urllib.request.urlopen(url + path, timeout=5).read()
        except OSError:
            sys.exit(0)
    time.sleep(0.25)
"""


def specs(duration: float | None = None) -> tuple[VehicleSpec, ControllerSpec]:
    vehicle = VehicleSpec(scenario=get_manoeuvre("dlc"), preset=get_preset("loaded"), duration_s=duration)
    return vehicle, ControllerSpec(controller=load_controller(default_controller_path("hinf")))


@contextlib.contextmanager
def viewer(url: str):
    """A browser on the page while the block runs: chromium via Playwright, else a polling process."""
    chromium = shutil.which("chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if chromium and sync_playwright:
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = b.new_page()
            page.goto(url)
            yield "chromium (Playwright)"
            b.close()
        return
    p = subprocess.Popen([sys.executable, "-c", POLLER, url])
    try:
        yield "a polling process (no chromium or Playwright here)"
    finally:
        p.terminate()
        p.wait()


def sim_speed(repeats: int) -> None:
    vehicle, controller = specs()
    seconds = vehicle.duration_ns / 1e9
    server = ViewServer("127.0.0.1:0", "benchmark", controls=False)
    plain, viewed = [], []
    try:
        with viewer(server.url) as who:
            time.sleep(1.0)  # the page is loaded and polling
            for _ in range(repeats):
                t0 = time.perf_counter()
                simulate(vehicle, controller)
                plain.append(time.perf_counter() - t0)
                tap = ViewTap(server.link, command="sim", speed=0)
                t0 = time.perf_counter()
                s = simulate(vehicle, controller, attach=tap.attach).summary
                viewed.append(time.perf_counter() - t0)
                tap.finish(s)
    finally:
        server.close()
    a, b = seconds / min(plain), seconds / min(viewed)
    cost = 1 - b / a
    row("virtual-time speed with the view and a browser (dlc, loaded, unpaced, best of "
        f"{repeats})", f"{b:.1f}x real time with, {a:.1f}x without: {100 * cost:+.1f} % slower",
        f"the same run without the view; browser: {who}", "<= 5 %", "<= 2 %",
        verdict(cost, 0.05, 0.02, lower_is_better=True))


def realtime_pair(duration: float, tap: ViewTap | None, scale: float) -> dict:
    vehicle, controller = specs(duration)
    origin = time.perf_counter_ns() + 300_000_000
    stop = threading.Event()

    def ctl() -> None:
        try:
            run_realtime(controller, "virtual", "canhil-bench-view", stop=stop,
                         clock=RealTimeClock(scale, origin_ns=origin))
        except LatenessError as exc:  # the host could not keep up: the vehicle's figures say so
            print(f"  controller stopped: {exc}")

    th = threading.Thread(target=ctl)
    th.start()
    try:
        return run_realtime(vehicle, "virtual", "canhil-bench-view", stop=threading.Event(),
                            clock=RealTimeClock(scale, origin_ns=origin),
                            attach=None if tap is None else tap.attach)
    finally:
        stop.set()
        th.join()


def realtime(duration: float, repeats: int, scale: float) -> None:
    sys.setswitchinterval(0.0002)  # two ECU threads share one interpreter lock: hand it over often
    server = ViewServer("127.0.0.1:0", "benchmark", controls=False)
    figures: dict[str, list[tuple[float, float]]] = {"without": [], "with": []}
    try:
        with viewer(server.url) as who:
            time.sleep(1.0)
            for _ in range(repeats):
                for name in ("without", "with"):
                    tap = ViewTap(server.link, command="vehicle") if name == "with" else None
                    try:
                        s = realtime_pair(duration, tap, scale)
                    except LatenessError as exc:
                        print(f"  real time {name} the view: stopped: {exc}")
                        continue
                    if tap is not None:
                        tap.finish(s)
                    figures[name].append((s["lateness_s"]["p99_s"], s["emit_lateness_s"]["p99_s"]))
    finally:
        server.close()
    if not figures["with"] or not figures["without"]:
        row("real-time lateness with the view", "the host could not keep up", "", "", "", "NOT MEASURED")
        return
    med = lambda xs: sorted(xs)[len(xs) // 2]  # noqa: E731
    late = {k: med([f[0] for f in v]) for k, v in figures.items()}
    emit = {k: med([f[1] for f in v]) for k, v in figures.items()}
    extra = late["with"] - late["without"]
    row(f"vehicle ECU lateness p99 with the view and a browser ({duration:g} s runs at time scale {scale:g}, "
        f"median of {repeats})",
        f"{1e6 * late['with']:.0f} us with, {1e6 * late['without']:.0f} us without ({1e6 * extra:+.0f} us); "
        f"emission error p99 {1e6 * emit['with']:.0f} us with, {1e6 * emit['without']:.0f} us without",
        f"the same run without the view; browser: {who}", "<= +200 us", "<= +50 us",
        verdict(extra, 200e-6, 50e-6, lower_is_better=True))


def memory_child(seconds: float) -> None:
    vehicle, controller = specs(seconds)
    server = ViewServer("127.0.0.1:0", "benchmark", controls=False)
    try:
        with viewer(server.url):
            tap = ViewTap(server.link, command="sim", speed=0)
            t0 = time.perf_counter()
            s = simulate(vehicle, controller, attach=tap.attach).summary
            wall = time.perf_counter() - t0
            tap.finish(s)
            time.sleep(1.0)
            status = open(f"/proc/{server.process.pid}/status").read()
            server_kib = int(next(line.split()[1] for line in status.splitlines() if line.startswith("VmHWM")))
    finally:
        server.close()
    print(json.dumps({"seconds": seconds, "wall_s": wall, "loop_mib": resource.getrusage(
        resource.RUSAGE_SELF).ru_maxrss / 1024, "server_mib": server_kib / 1024}))


def memory(minutes: float) -> None:
    out = []
    for seconds in (60.0, minutes * 60.0):
        p = subprocess.run([sys.executable, __file__, "--memory-child", str(seconds)], capture_output=True,
                           text=True, check=True)
        out.append(json.loads(p.stdout.strip().splitlines()[-1]))
    one, end = out
    print(f"memory with the view: after 1 min of emulated time the loop {one['loop_mib']:.1f} MiB, the server "
          f"{one['server_mib']:.1f} MiB; after {end['seconds'] / 60:g} min the loop {end['loop_mib']:.1f} MiB, "
          f"the server {end['server_mib']:.1f} MiB (ratios {end['loop_mib'] / one['loop_mib']:.3f}, "
          f"{end['server_mib'] / one['server_mib']:.3f}; the long run {end['seconds'] / end['wall_s']:.1f}x real time)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 repeats, 2 s real-time runs, 2 min memory run (CI)")
    ap.add_argument("--minutes", type=float, default=60.0, help="length of the long memory run (default 60)")
    ap.add_argument("--repeats", type=int, help="runs of each kind (default 5; 2 with --quick)")
    ap.add_argument("--time-scale", type=float, default=1.0,
                    help="real-time runs this many times slower than real time (a busy host: 2 or more)")
    ap.add_argument("--memory-child", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_child is not None:
        memory_child(args.memory_child)
        return
    print(host_load())
    repeats = args.repeats or (2 if args.quick else 5)
    sim_speed(repeats)
    realtime(2.0 if args.quick else 10.0, repeats, args.time_scale)
    memory(2.0 if args.quick else args.minutes)
    print(host_load())


if __name__ == "__main__":
    main()
