"""Bus engine throughput against the physical maximum of a 1 Mbit/s bus near full load.

Traffic: 40 periodic 8-byte messages from 8 nodes, periods scaled so the bus is ~95 % loaded with exact
frame lengths; every payload is fresh random bytes (a cached frame would hide the CRC and stuffing cost).
Measured in frames per second of CPU time (the host is shared; one thread), then as a ratio to the frames per
second the emulated bus carries (bit rate / mean exact frame length, ~8 700 for 8-byte frames):

- engine:     queue + arbitrate + time pre-built frames (exact CRC-15 and stuffing computed per frame)
- end-to-end: restbus releases (random payloads) + engine + per-message statistics (``canhil bus simulate``)
- parts:      the cost of each stage alone, to show what limits the total (a restbus frame's Frame object is
              built only when something asks for it: a trace writer)
- memory:     peak traced memory of the end-to-end run for 2 and 16 emulated seconds (must not grow)

- bus simulate: ``canhil bus simulate`` as a fresh process (start-up included) on a DBC of 40 messages of
              the same kind at whole-millisecond cycle times, 10 emulated seconds, frames per wall second against
              the physical maximum; the best of 5 runs (2 with ``--quick``), canhil's bytecode written first

Required: engine 50x, end to end 25x; goal 100x. Run: python benchmarks/bus_engine.py [--quick] [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import random
import tempfile
import time
import tracemalloc
from fractions import Fraction
from pathlib import Path

from _report import CANHIL, best_child, compile_bytecode, host_load, row, verdict
from cantools.database.can import Database, Message, Node

from canhil.bus.engine import BusEngine
from canhil.bus.frame import frame_bits
from canhil.bus.restbus import PeriodicMessage, Restbus
from canhil.bus.session import BusSession
from canhil.bus.stats import BusMonitor
from canhil.bus.units import BitTiming

BITRATE = 1_000_000
TARGET_LOAD = 0.95
MEAN_FRAME_BITS = 115  # an 8-byte 11-bit frame with typical stuffing, for sizing the periods
ENGINE_REQUIRED, E2E_REQUIRED, GOAL = 50.0, 25.0, 100.0  # x the physical maximum
CLI_PERIODS_MS = [2, 3, 3, 7, 7, 7, 14, 14, 14, 14] * 4  # whole ms for a DBC: about 86 % load at 1 Mbit/s
# The process figure: start-up is a constant 0.1 s or so, so a shorter run measures mostly the start-up; one run
# on a shared host is one sample of its noise.
CLI_SECONDS, CLI_REPEAT, CLI_QUICK_REPEAT = 10.0, 5, 2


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
    engine = BusEngine(BitTiming(BITRATE))
    for node in dict.fromkeys(r.node for r in rels):
        engine.add_node(node)
    frames = busy = 0
    i, n = 0, len(rels)
    start = time.process_time()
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
    return time.process_time() - start, frames, busy


def bench_end_to_end(until: int) -> tuple[float, int]:
    start = time.process_time()
    bus = BusSession(BitTiming(BITRATE), restbus=Restbus(messages(), seed=1))  # the monitor sees every frame
    frames = 0
    for _ in bus.run(until):
        frames += 1
    bus.summary(until)
    return time.process_time() - start, frames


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
    start = time.process_time()
    for f in frames:
        frame_bits(f)
    out["exact bits (CRC + stuffing)"] = time.process_time() - start
    start = time.process_time()
    rb = Restbus(messages(), seed=1)
    sink = BusEngine(BitTiming(BITRATE))
    for node in rb.nodes:
        sink.add_node(node)
    rb.queue_due(sink, rels[-1].time)
    out["restbus release queued (random payload)"] = time.process_time() - start
    start = time.process_time()
    for f in frames:
        f.with_data(f.data)
    out["a Frame object, built only for a trace writer"] = time.process_time() - start
    monitor = BusMonitor(BitTiming(BITRATE))
    engine = BusEngine(BitTiming(BITRATE))
    engine.add_node("n")
    recs = [engine.queue("n", f, 0, "m") for f in frames[:1]]
    rec = recs[0]
    rec.start, rec.end = 0, 100
    finished = [rec] * len(frames)
    start = time.process_time()
    monitor.frames(finished)
    out["statistics per frame"] = time.process_time() - start
    return {k: v / len(frames) * 1e6 for k, v in out.items()}


def cli_dbc(path: Path) -> None:
    """A DBC of 40 periodic 8-byte messages from 8 nodes (cantools writes it)."""
    rng = random.Random(0)
    ids = sorted(rng.sample(range(0x7FF), len(CLI_PERIODS_MS)))
    msgs = [Message(ids[i], f"m{i:02d}", 8, [], cycle_time=p, senders=[f"node{i % 8}"])
            for i, p in enumerate(CLI_PERIODS_MS)]
    path.write_text(Database(messages=msgs, nodes=[Node(f"node{i}") for i in range(8)]).as_dbc_string())


def bench_cli(seconds: float, repeat: int) -> tuple[float, float, int, float]:
    """(best wall s, best CPU s, frames, mean exact bits) of ``canhil bus simulate`` at 1 Mbit/s."""
    with tempfile.TemporaryDirectory() as tmp:
        dbc = Path(tmp) / "bench.dbc"
        cli_dbc(dbc)
        cmd = [*CANHIL, "bus", "simulate", str(dbc), "--bitrate", str(BITRATE), "--duration", f"{seconds:g}",
               "--phasing", "random", "--json"]
        wall, cpu, out = best_child(cmd, repeat)
    doc = json.loads(out)
    frames = sum(m["count"] for m in doc["messages"])
    return wall, cpu, frames, doc["bus_load"]["mean"] * seconds * BITRATE / frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="emulated seconds per measurement")
    ap.add_argument("--repeat", type=int, default=3, help="keep the best of this many runs (shared CPUs)")
    ap.add_argument("--quick", action="store_true",
                    help="1 emulated second, one run each, no parts or memory; bus simulate best of 2 (CI)")
    args = ap.parse_args()
    if args.quick:
        args.seconds, args.repeat = 1.0, 1
    print(host_load())
    compile_bytecode()  # as the installed package has it: otherwise every fresh process compiles canhil's source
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
    row("bus engine, 1 Mbit/s, exact stuffing", f"{engine_fps:.0f} frames/s = {engine_fps / physical:.1f}x physical "
        f"({args.seconds / elapsed:.1f}x real time at {bus_fps:.0f} frames/s)",
        f"physical maximum {physical:.0f} frames/s", f">= {ENGINE_REQUIRED:g}x", f">= {GOAL:g}x",
        verdict(engine_fps / physical, ENGINE_REQUIRED, GOAL))
    elapsed, frames = min(bench_end_to_end(until) for _ in range(args.repeat))
    e2e_fps = frames / elapsed
    row("end to end in process (restbus + engine + statistics)", f"{e2e_fps:.0f} frames/s = "
        f"{e2e_fps / physical:.1f}x physical", f"physical maximum {physical:.0f} frames/s",
        f">= {E2E_REQUIRED:g}x", f">= {GOAL:g}x", verdict(e2e_fps / physical, E2E_REQUIRED, GOAL))
    cli_repeat = CLI_QUICK_REPEAT if args.quick else CLI_REPEAT
    wall, cpu, frames, cli_bits = bench_cli(CLI_SECONDS, cli_repeat)
    cli_physical = BITRATE / cli_bits
    row(f"canhil bus simulate ({CLI_SECONDS:g} s emulated), incl. start-up",
        f"{frames / wall:.0f} frames/s by wall ({wall:.3f} s, best of {cli_repeat}) = "
        f"{frames / wall / cli_physical:.1f}x physical, {frames / cpu / cli_physical:.1f}x by CPU",
        f"physical maximum {cli_physical:.0f} frames/s (mean frame {cli_bits:.1f} bits)", f">= {E2E_REQUIRED:g}x",
        f">= {GOAL:g}x", verdict(frames / wall / cli_physical, E2E_REQUIRED, GOAL))
    if args.quick:
        print(host_load())
        return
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
    print(host_load())


if __name__ == "__main__":
    main()
