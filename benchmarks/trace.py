"""Trace decoding and review speed against their anchors, and memory on a long log.

1. A candump log of 1 000 000 lines with this DBC's traffic mix (every message at its GenMsgCycleTime with a
   random phase, payloads from the codecs with values that follow random walks, as in a recorded drive, and
   valid E2E counters and CRCs).
2. Figures, each against its anchor measured in the same run, in CPU time (user + system) of the process:
   - ``canhil trace decode`` (text) against ``cantools decode --single-line`` (the same text) on that log
     (canhil's figures: the least CPU time of 3 runs);
   - the same on a real car's candump recording: the slice shipped in ``tests/data/corpus/testdrive`` (with
     the DBC its recorder wrote for it), repeated to the log's size in copies that follow each other in time,
     and with ``--real-log``/``--real-dbc`` on a log of the user's own;
   - ``canhil trace decode --json-lines`` against the text path;
   - the same on uniformly random values (the worst case for the decoder's caches; no threshold);
   - ``canhil trace review --bitrate`` on a 10 000 000-line log (time-shifted copies of the first one): CPU
     seconds and peak resident memory, and the peak memory of ``canhil trace decode`` on it.
   ``--quick`` uses 100 000 lines and a 1 000 000-line long log (the review's figure scaled to 10 M lines).

Run: ``python benchmarks/trace.py [--quick] [--lines N] [--big-lines N] [--skip-big] [--real-log LOG --real-dbc
DBC [--no-strict]]``.
"""

from __future__ import annotations

import argparse
import gzip
import heapq
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _report import CANHIL, compile_bytecode, host_load, row, verdict

from canhil.codec import build_codecs, default_dbc_path, load_database
from canhil.trace.candump import format_frame

START_S = 1_700_000_000.0
REAL_CAR = Path(__file__).resolve().parent.parent / "tests" / "data" / "corpus" / "testdrive"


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
    """``copies`` back-to-back copies of a candump log (timestamps with 6 decimals), each shifted by ``period_s``
    (E2E counters jump once per copy). Shifted in whole microseconds: a float sum moves some stamps by one."""
    period_us = round(period_s * 1e6)
    with dst.open("w") as out:
        for k in range(copies):
            with src.open() as f:
                out.writelines(_shifted(line, k * period_us) for line in f)


def _shifted(line: str, us: int) -> str:
    close = line.index(")")
    seconds, micros = divmod(int(line[1:close].replace(".", "")) + us, 1_000_000)
    return f"({seconds}.{micros:06d}{line[close:]}"


def real_car(tmp: Path, lines: int) -> tuple[Path, Path, int, int]:
    """(log, DBC, copies, lines of a copy): the shipped real car's recording in back-to-back copies, each
    shifted past the end of the one before so that the timestamps keep increasing, to about ``lines`` lines;
    log and DBC uncompressed, as ``cantools decode`` reads neither gzip."""
    slice_, dbc = tmp / "real-slice.log", tmp / "real.dbc"
    slice_.write_bytes(gzip.decompress((REAL_CAR / "TestDrive_CAN.head.log.gz").read_bytes()))
    dbc.write_bytes(gzip.decompress((REAL_CAR / "ReferenceDBC.dbc.gz").read_bytes()))
    stamps = [float(line[1:line.index(")")]) for line in slice_.read_text().splitlines()]
    copies = max(1, round(lines / len(stamps)))
    log = tmp / "real.log"
    replicate(slice_, log, copies, stamps[-1] - stamps[0] + 0.01)
    return log, dbc, copies, len(stamps)


def run_process(args: list[str], stdin: Path | None = None) -> tuple[float, float]:
    """(CPU seconds (user + system), peak resident MB) of one child process, its output discarded.

    CPU time rather than wall time: the machine is shared, and wall time mostly measures the neighbours.
    """
    with open(os.devnull, "w") as null, (stdin.open() if stdin else open(os.devnull)) as inp:
        proc = subprocess.Popen(args, stdin=inp, stdout=null, stderr=subprocess.PIPE, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        err = proc.stderr.read() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args[:4])} failed: {err.strip()[-300:]}")
    return usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024


DECODE_REQUIRED, DECODE_GOAL = 8.0, 10.0  # canhil trace decode / cantools decode, CPU time
REAL_REQUIRED = 5.0  # the same on a real car's log
JSON_REQUIRED, JSON_GOAL = 1.0, 2.0  # --json-lines / the text path
REPEAT = 3  # runs of each canhil decode (the least CPU time is kept)
REVIEW_LINES = 10_000_000
REVIEW_REQUIRED_S, REVIEW_GOAL_S, MAX_RSS_MB = 50.0, 25.0, 300.0


def compare_cli(log: Path, lines: int, dbc: str, what: str, thresholds: bool = True,
                required: float = DECODE_REQUIRED, strict: bool = True) -> None:
    """Text and JSON lines of ``canhil trace decode`` against ``cantools decode --single-line``, both loading
    ``dbc`` strictly or (``strict`` false) with ``--no-strict``.

    canhil's two outputs are each the least CPU time of :data:`REPEAT` runs, taken in turn: a single run of
    half a second varies by a tenth on a shared host, as much as the difference measured between them."""
    loose = [] if strict else ["--no-strict"]
    decode = [*CANHIL, "trace", "decode", str(log), "--dbc", dbc, *loose]
    theirs, _ = run_process([sys.executable, "-m", "cantools", "decode", "--single-line", *loose, dbc], stdin=log)
    runs = [(run_process(decode)[0], run_process([*decode, "--json-lines"])[0]) for _ in range(REPEAT)]
    text, as_json = min(r[0] for r in runs), min(r[1] for r in runs)
    print(f"{what}, {lines} lines: cantools decode {theirs:.2f} s, canhil trace decode {text:.2f} s, "
          f"--json-lines {as_json:.2f} s CPU (best of {REPEAT}; {lines / text:.0f} lines per CPU second as text)")
    ratio, json_ratio = theirs / text, text / as_json
    if not thresholds:
        print(f"  (no threshold) decode {ratio:.2f}x cantools decode; --json-lines {json_ratio:.2f}x the text path")
        return
    row(f"trace decode text, {what}", f"{ratio:.2f}x", "cantools decode --single-line (CPU)",
        f">= {required:g}x", f">= {DECODE_GOAL:g}x", verdict(ratio, required, DECODE_GOAL))
    row(f"trace decode --json-lines, {what}", f"{json_ratio:.2f}x", "the text path (CPU)",
        f">= {JSON_REQUIRED:g}x", f">= {JSON_GOAL:g}x", verdict(json_ratio, JSON_REQUIRED, JSON_GOAL))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100 000 lines, a 1 000 000-line long log (CI)")
    ap.add_argument("--lines", type=int, help="lines of the log (default 1 000 000)")
    ap.add_argument("--big-lines", type=int, help="lines of the long log (default 10 000 000)")
    ap.add_argument("--skip-big", action="store_true", help="no long log: no review or memory figures")
    ap.add_argument("--real-log", type=Path, metavar="LOG", help="also compare on this candump log (a real car's)")
    ap.add_argument("--real-dbc", type=Path, metavar="DBC", help="the DBC of --real-log")
    ap.add_argument("--no-strict", action="store_true", help="load --real-dbc as cantools decode --no-strict")
    args = ap.parse_args()
    lines = args.lines or (100_000 if args.quick else 1_000_000)
    big_lines = args.big_lines or (1_000_000 if args.quick else REVIEW_LINES)
    dbc = str(default_dbc_path())
    print(host_load())
    compile_bytecode()
    if args.real_log is not None:
        if args.real_dbc is None:
            ap.error("--real-log needs --real-dbc")
        with args.real_log.open() as f:
            real_lines = sum(1 for _ in f)
        compare_cli(args.real_log, real_lines, str(args.real_dbc), f"real-car log {args.real_log.name}",
                    required=REAL_REQUIRED, strict=not args.no_strict)
    with tempfile.TemporaryDirectory(prefix="canhil-trace-bench-") as tmp:
        real, real_dbc, copies, each = real_car(Path(tmp), lines)
        # its DBC has overlapping signals (the recorder's byte-by-byte view beside the named ones): loose loading
        compare_cli(real, copies * each, str(real_dbc), f"real-car log TestDrive_CAN ({copies} copies of the "
                    f"{each} lines shipped)", required=REAL_REQUIRED, strict=False)
        real.unlink()
        log = Path(tmp) / "mix.log"
        start = time.perf_counter()
        duration = generate(log, lines)
        print(f"generated {lines} lines ({duration:.0f} s of bus traffic, "
              f"{log.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - start:.1f} s")
        compare_cli(log, lines, dbc, "recorded-like values")
        rough = Path(tmp) / "random.log"
        generate(rough, lines // 5, seed=3, smooth=False)
        compare_cli(rough, lines // 5, dbc, "uniformly random values (worst case)", thresholds=False)
        rough.unlink()
        if args.skip_big:
            print(host_load())
            return
        big = Path(tmp) / "big.log"
        copies = max(1, round(big_lines / lines))
        replicate(log, big, copies, duration + 0.01)
        big_lines = copies * lines
        print(f"wrote {copies} time-shifted copies of it: {big_lines} lines ({big.stat().st_size / 1e6:.0f} MB)")
        log.unlink()
        cpu, rss = run_process([*CANHIL, "trace", "review", str(big), "--dbc", dbc, "--bitrate", "500000"])
        scaled = cpu * REVIEW_LINES / big_lines
        print(f"trace review --bitrate: {cpu:.1f} s CPU on {big_lines} lines, peak RSS {rss:.0f} MB")
        row(f"trace review --bitrate, {REVIEW_LINES} lines, CPU", f"{scaled:.1f} s"
            + ("" if big_lines == REVIEW_LINES else f" (scaled from {big_lines} lines)"), "none",
            f"<= {REVIEW_REQUIRED_S:g} s", f"<= {REVIEW_GOAL_S:g} s",
            verdict(scaled, REVIEW_REQUIRED_S, REVIEW_GOAL_S, lower_is_better=True))
        row(f"trace review --bitrate, {big_lines} lines, peak RSS", f"{rss:.0f} MB", "none",
            f"<= {MAX_RSS_MB:g} MB", f"<= {MAX_RSS_MB:g} MB",
            verdict(rss, MAX_RSS_MB, MAX_RSS_MB, lower_is_better=True))
        _, rss = run_process([*CANHIL, "trace", "decode", str(big), "--dbc", dbc])
        row(f"trace decode, {big_lines} lines, peak RSS", f"{rss:.0f} MB", "none", f"<= {MAX_RSS_MB:g} MB",
            f"<= {MAX_RSS_MB:g} MB", verdict(rss, MAX_RSS_MB, MAX_RSS_MB, lower_is_better=True))
    print(host_load())


if __name__ == "__main__":
    main()
