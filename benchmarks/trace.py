"""Trace decoding speed against cantools, and memory on a long log.

1. A 1 000 000-line candump log with this DBC's traffic mix (every message at its GenMsgCycleTime with a
   random phase, payloads from the codecs with values that change and valid E2E counters/CRCs).
2. Full decode with all signals, in one run on the same file:
   - command line: ``canhil trace decode`` (text and ``--json-lines``) vs ``cantools decode --single-line``
     (same output text), stdout to /dev/null, CPU time (user + system) of each process; with ``--real-log``
     and ``--real-dbc`` also on a recorded log of a real car;
   - library: canhil's LogReader + per-message decoders vs cantools' ``logreader.Parser`` +
     ``Database.decode_message``, both to dicts of physical values.
   Printed as lines per second and as the ratio canhil / cantools.
3. Peak resident memory of ``canhil trace decode`` and ``canhil trace review`` on a 10 000 000-line log
   (written to a temporary directory and deleted afterwards).

Run: ``python benchmarks/trace.py [--lines N] [--big-lines N] [--skip-big] [--real-log LOG --real-dbc DBC]``.
"""

from __future__ import annotations

import argparse
import heapq
import os
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from canhil.codec import build_codecs, default_dbc_path, load_database
from canhil.errors import E2EError
from canhil.trace.candump import format_frame

START_S = 1_700_000_000.0


class Walk:
    """A signal's raw value as a bounded random walk: real signals change a little from frame to frame."""

    def __init__(self, lo: int, hi: int, rnd: random.Random) -> None:
        self.lo, self.hi, self.rnd = lo, hi, rnd
        self.value = rnd.randint(lo, hi)
        self.step = max(1, (hi - lo) // 2000)

    def next(self) -> int:
        self.value = min(self.hi, max(self.lo, self.value + self.rnd.randint(-self.step, self.step)))
        return self.value


def generate(path: Path, lines: int, seed: int = 1, t0: float = START_S, smooth: bool = True) -> float:
    """Write ``lines`` frames of the DBC's periodic traffic; returns the log's duration in seconds.

    ``smooth``: values follow random walks (as in a recorded drive); otherwise every value is uniformly random
    over the signal's range on every frame (the worst case for the decoder's caches).
    """
    codecs = [c for c in build_codecs(load_database()).values() if c.cycle_time_ms]
    rnd = random.Random(seed)
    heap = [(rnd.uniform(0, c.cycle_time_ms / 1000), i) for i, c in enumerate(codecs)]
    heapq.heapify(heap)
    signals = [[(s, Walk(*s.raw_bounds(), rnd)) for s in c.signals] for c in codecs]
    t = 0.0
    with path.open("w") as f:
        out = []
        for _ in range(lines):
            t, i = heapq.heappop(heap)
            c = codecs[i]
            if smooth:
                values = {s.name: w.next() * s.scale + s.offset for s, w in signals[i]}
            else:
                values = {s.name: rnd.randint(w.lo, w.hi) * s.scale + s.offset for s, w in signals[i]}
            counter = int(values["AliveCounter"]) % 15 if c.data_id is not None else None
            text = format_frame(c.frame_id, c.encode(values, counter=counter), extended=c.extended)
            out.append(f"({t0 + t:.6f}) can0 {text}\n")
            heapq.heappush(heap, (t + c.cycle_time_ms / 1000 + rnd.uniform(-2e-5, 2e-5), i))
            if len(out) >= 10_000:
                f.writelines(out)
                out.clear()
        f.writelines(out)
    return t


def replicate(src: Path, dst: Path, copies: int, period_s: float) -> None:
    """``copies`` back-to-back copies of a log, each shifted by ``period_s`` (E2E counters jump once per copy)."""
    with dst.open("w") as out:
        for k in range(copies):
            shift = k * period_s
            with src.open() as f:
                out.writelines(f"({float(line[1:line.index(')')]) + shift:.6f}{line[line.index(')'):]}"
                               for line in f)


def run_process(args: list[str], stdin: Path | None = None) -> float:
    """CPU seconds (user + system) of one child process, its output discarded.

    CPU time rather than wall time: the machine is shared, and wall time mostly measures the neighbours.
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(os.devnull, "w") as null, (stdin.open() if stdin else open(os.devnull)) as inp:
        proc = subprocess.run(args, stdin=inp, stdout=null, stderr=subprocess.PIPE, text=True)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(args[:4])} failed: {proc.stderr.strip()[-300:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


_MEASURE = """
import os, resource, sys
import canhil.cli
sys.stdout = open(os.devnull, "w")
rc = canhil.cli.main(sys.argv[1:])
print("RSS", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
sys.exit(rc)
"""


def peak_rss_mb(args: list[str]) -> float:
    """Peak resident memory (MB) of ``canhil ARGS`` in a fresh process, as it reports it itself."""
    proc = subprocess.run([sys.executable, "-c", _MEASURE, *args], capture_output=True, text=True)
    lines = [x for x in proc.stderr.splitlines() if x.startswith("RSS ")]
    if not lines:
        raise SystemExit(f"canhil {' '.join(args[:2])} failed: {proc.stderr.strip()[-300:]}")
    return int(lines[-1].split()[1]) / 1024


def library_canhil(log: Path) -> int:
    from canhil.trace.reader import LogReader

    codecs = build_codecs(load_database())
    n = 0
    for frame in LogReader(log):
        codec = codecs.get((frame.can_id, frame.extended))
        if codec is not None:
            try:
                codec.decode(frame.data)  # length and CRC checked
            except E2EError:
                pass
        n += 1
    return n


def library_cantools(log: Path) -> int:
    import cantools

    db = cantools.database.load_file(str(default_dbc_path()))
    n = 0
    with log.open() as f:
        for frame in cantools.logreader.Parser(f):
            db.decode_message(frame.frame_id, frame.data, decode_choices=False)
            n += 1
    return n


def compare_cli(log: Path, lines: int, dbc: str, what: str) -> None:
    """Text and JSON lines of ``canhil trace decode`` against ``cantools decode --single-line``."""
    decode = [sys.executable, "-m", "canhil", "trace", "decode", str(log), "--dbc", dbc]
    ours = run_process(decode)
    as_json = run_process([*decode, "--json-lines"])
    theirs = run_process([sys.executable, "-m", "cantools", "decode", "--single-line", dbc], stdin=log)
    print(f"command line, {lines} lines, {what}:")
    print(f"  canhil trace decode      {lines / ours:10.0f} lines per CPU second ({ours:.1f} s)")
    print(f"  ... --json-lines         {lines / as_json:10.0f} lines per CPU second ({as_json:.1f} s)")
    print(f"  cantools decode -s       {lines / theirs:10.0f} lines per CPU second ({theirs:.1f} s)")
    print(f"  ratio canhil / cantools  {theirs / ours:10.2f}x  [required >= 5, goal 10]")
    print(f"  ratio json / text        {ours / as_json:10.2f}x  [required >= 1]")


def timed(fn, *args) -> tuple[float, int]:
    """(CPU seconds of this process, result) of ``fn(*args)``."""
    start = time.process_time()
    n = fn(*args)
    return time.process_time() - start, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=1_000_000)
    ap.add_argument("--big-lines", type=int, default=10_000_000)
    ap.add_argument("--skip-big", action="store_true")
    ap.add_argument("--real-log", type=Path, metavar="LOG", help="also compare on this candump log (a real car's)")
    ap.add_argument("--real-dbc", type=Path, metavar="DBC", help="the DBC of --real-log")
    args = ap.parse_args()
    dbc = str(default_dbc_path())
    if args.real_log is not None:
        if args.real_dbc is None:
            ap.error("--real-log needs --real-dbc")
        with args.real_log.open() as f:
            lines = sum(1 for _ in f)
        compare_cli(args.real_log, lines, str(args.real_dbc), f"real-car log {args.real_log.name}")
    with tempfile.TemporaryDirectory(prefix="canhil-trace-bench-") as tmp:
        log = Path(tmp) / "mix.log"
        start = time.perf_counter()
        duration = generate(log, args.lines)
        print(f"generated {args.lines} lines ({duration:.0f} s of bus traffic, "
              f"{log.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - start:.1f} s")

        compare_cli(log, args.lines, dbc, "recorded-like values")

        ours, n1 = timed(library_canhil, log)
        theirs, n2 = timed(library_cantools, log)
        print(f"library, {n1} frames, decoded to dicts of physical values:")
        print(f"  canhil reader+decoders   {n1 / ours:10.0f} frames per CPU second")
        print(f"  cantools Parser+decode   {n2 / theirs:10.0f} frames per CPU second")
        print(f"  ratio canhil / cantools  {(n1 / ours) / (n2 / theirs):10.2f}x")

        rough = Path(tmp) / "random.log"
        generate(rough, args.lines // 5, seed=3, smooth=False)
        compare_cli(rough, args.lines // 5, dbc, "uniformly random values (worst case)")
        rough.unlink()
        if args.skip_big:
            return
        big = Path(tmp) / "big.log"
        start = time.perf_counter()
        copies = max(1, round(args.big_lines / args.lines))
        replicate(log, big, copies, duration + 0.01)
        print(f"wrote {copies} time-shifted copies of it: {copies * args.lines} lines "
              f"({big.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - start:.1f} s")
        log.unlink()
        for action, extra in (("decode", []), ("review", ["--bitrate", "500000"])):
            start = time.perf_counter()
            rss = peak_rss_mb(["trace", action, str(big), "--dbc", dbc, *extra])
            wall = time.perf_counter() - start
            print(f"peak RSS      canhil trace {action:<7} {rss:8.0f} MB on {args.big_lines} lines "
                  f"({wall:.0f} s, {args.big_lines / wall:.0f} lines/s) [goal < 300 MB]")


if __name__ == "__main__":
    main()
