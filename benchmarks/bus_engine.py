"""Bus engine throughput against the physical maximum of a 1 Mbit/s bus near full load.

Traffic: 40 periodic 8-byte messages from 8 nodes, periods scaled so the bus is ~95 % loaded with exact
frame lengths; every payload is fresh random bytes (a cached frame would hide the CRC and stuffing cost).
Measured, in frames per second of wall time, then as a ratio to the frames per second the emulated bus carries
(bit rate / mean exact frame length, ~8 700 for 8-byte frames):

- engine:     queue + arbitrate + time pre-built frames (exact CRC-15 and stuffing computed per frame)
- end-to-end: restbus releases (random payloads) + engine + per-message statistics (``canhil bus simulate``)
- parts:      the cost of each stage alone, to show what limits the total
- memory:     peak traced memory of the end-to-end run for 2 and 16 emulated seconds (must not grow)

Goal: 20x required, 100x aimed at. Run: python benchmarks/bus_engine.py [--seconds S]
"""

from __future__ import annotations

import argparse
import random
import time
import tracemalloc
from fractions import Fraction

from canhil.bus.engine import BusEngine
from canhil.bus.frame import _exact_and_key
from canhil.bus.restbus import PeriodicMessage, Restbus, run
from canhil.bus.stats import BusMonitor

BITRATE = 1_000_000
TARGET_LOAD = 0.95
MEAN_FRAME_BITS = 115  # an 8-byte 11-bit frame with typical stuffing, for sizing the periods
REQUIRED, GOAL = 20.0, 100.0


def messages() -> list[PeriodicMessage]:
    rng = random.Random(0)
    periods_ms = [1, 2, 2, 5, 5, 5, 10, 10, 10, 10] * 4
    ids = sorted(rng.sample(range(0x7FF), len(periods_ms)))
    load = sum(MEAN_FRAME_BITS / (p * BITRATE / 1000) for p in periods_ms)
    scale = load / TARGET_LOAD
    return [
        PeriodicMessage(f"m{i:02d}", f"node{i % 8}", ids[i], False, 8, Fraction(round(p * BITRATE / 1000 * scale)))
        for i, p in enumerate(periods_ms)
    ]


def releases(seconds: float) -> list:
    """Every release of the run, built before timing (random payloads, so no two frames alike)."""
    return list(Restbus(messages(), seed=1).releases(int(seconds * BITRATE)))


def bench_engine(rels: list, until: int, step: int = 10_000) -> tuple[float, int, int]:
    """(seconds, frames, busy bits) to queue and run pre-built frames."""
    engine = BusEngine(BITRATE)
    for node in dict.fromkeys(r.node for r in rels):
        engine.add_node(node)
    frames = busy = 0
    i, n = 0, len(rels)
    start = time.perf_counter()
    t = 0
    while t < until:
        t = min(t + step, until)
        while i < n and rels[i].time <= t:
            r = rels[i]
            engine.queue(r.node, r.frame, r.time, r.message)
            i += 1
        for rec in engine.advance(t):
            frames += 1
            busy += rec.bits
    return time.perf_counter() - start, frames, busy


def bench_end_to_end(until: int) -> tuple[float, int]:
    start = time.perf_counter()
    engine = BusEngine(BITRATE)
    monitor = BusMonitor(BITRATE)
    frames = 0
    for rec in run(engine, Restbus(messages(), seed=1), until):
        monitor.frame(rec)
        frames += 1
    monitor.summary(until)
    return time.perf_counter() - start, frames


def bench_memory(seconds: float) -> tuple[int, float]:
    """(frames, peak KiB traced) of an end-to-end run; the per-frame records must not accumulate."""
    tracemalloc.start()
    _, frames = bench_end_to_end(int(seconds * BITRATE))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return frames, peak / 1024


def bench_parts(rels: list) -> dict[str, float]:
    """Microseconds per frame of each stage on its own."""
    frames = [r.frame for r in rels]
    out = {}
    start = time.perf_counter()
    for f in frames:
        _exact_and_key(f)
    out["exact bits (CRC + stuffing)"] = time.perf_counter() - start
    start = time.perf_counter()
    rb = Restbus(messages(), seed=1)
    for _ in rb.releases(rels[-1].time):
        pass
    out["restbus release + random frame"] = time.perf_counter() - start
    start = time.perf_counter()
    for f in frames:
        f.with_data(f.data)
    out["  of which a new Frame()"] = time.perf_counter() - start
    monitor = BusMonitor(BITRATE)
    engine = BusEngine(BITRATE)
    engine.add_node("n")
    recs = [engine.queue("n", f, 0, "m") for f in frames[:1]]
    rec = recs[0]
    rec.start, rec.end = 0, 100
    start = time.perf_counter()
    for _ in frames:
        monitor.frame(rec)
    out["statistics per frame"] = time.perf_counter() - start
    return {k: v / len(frames) * 1e6 for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="emulated seconds per measurement")
    ap.add_argument("--repeat", type=int, default=3, help="keep the best of this many runs (shared CPUs)")
    args = ap.parse_args()
    until = int(args.seconds * BITRATE)
    rels = releases(args.seconds)

    elapsed, frames, busy = min(bench_engine(rels, until) for _ in range(args.repeat))
    bus_fps = frames / args.seconds
    mean_bits = busy / frames
    physical = BITRATE / mean_bits
    print(
        f"traffic: {len(messages())} messages, {frames} frames in {args.seconds:g} s emulated, "
        f"load {busy / until:.1%}, mean exact frame {mean_bits:.1f} bits"
    )
    print(f"physical maximum of the bus: {physical:.0f} frames/s")
    engine_fps = frames / elapsed
    print(
        f"engine:     {engine_fps:9.0f} frames/s  = {engine_fps / physical:5.1f}x the physical maximum, "
        f"{elapsed / args.seconds:.3f} s per emulated second ({args.seconds / elapsed:.1f}x real time "
        f"at {bus_fps:.0f} frames/s)"
    )
    elapsed, frames = min(bench_end_to_end(until) for _ in range(args.repeat))
    e2e_fps = frames / elapsed
    print(f"end-to-end: {e2e_fps:9.0f} frames/s  = {e2e_fps / physical:5.1f}x the physical maximum")
    print(
        f"required {REQUIRED:g}x, goal {GOAL:g}x: engine {'meets' if engine_fps / physical >= REQUIRED else 'MISSES'}"
        f" the requirement, end-to-end {'meets' if e2e_fps / physical >= REQUIRED else 'MISSES'} it"
    )
    print("cost per frame of each stage alone (µs):")
    parts = [bench_parts(rels) for _ in range(args.repeat)]
    best = {name: min(p[name] for p in parts) for name in parts[0]}
    best["engine minus exact bits: queues, heap, records"] = 1e6 / engine_fps - best["exact bits (CRC + stuffing)"]
    for name, us in best.items():
        print(f"  {name:48} {us:6.2f}")
    print("memory (end-to-end, traced peak):")
    for seconds in (2.0, 16.0):
        frames, kib = bench_memory(seconds)
        print(f"  {seconds:4g} s emulated, {frames:6d} frames: {kib:7.0f} KiB")


if __name__ == "__main__":
    main()
