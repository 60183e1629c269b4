"""A fuzz run of the whole command line as a new user's mistakes would make it: every subcommand on bad input.

Each subcommand gets ``--per-command`` invocations (default 250: about 3 000 in all) built from its own
parser: an option that takes a number given an edge value (nan, 1e300, 1e-300, -0, a 400-digit number, ...),
a choice that does not exist, an unknown option, a missing value, random words, and random or mutated bytes
as each file it reads (DBC, controller, presets, keys, summary, log). On top: a 10 000-line candump log with
fuzzed lines through every trace action, and ``--dbcs`` mutated DBCs through ``bus analyze`` and ``sim``.

The invocations run in worker processes (``canhil.cli.main`` in-process, for speed) limited to 2 GB of
address space; one that has not ended after 30 s is a hang: its worker is killed and replaced. Valid command
lines whose work is long by request (a synthesis, the paper, a sweep, a day of emulated bus) are only
parsed, and counted as such. Printed: invocations, tracebacks (an exception escaping ``main``), unclean
ends (an exit status or error text other than canhil's), hangs, the slowest invocation and the peak RSS.
Exit status 1 if there is any traceback, unclean end or hang.

Run: python benchmarks/fuzz_cli.py [--quick] [--per-command N] [--dbcs N] [--seed S]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import resource
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _report import host_load

from canhil import cli
from canhil.cli import build_parser
from canhil.cli._common import subparsers
from canhil.codec.dbc import default_dbc_path
from canhil.control.law import default_controller_path
from canhil.trace.reader import LogReader

LIMIT_S = 30.0
LIMIT_BYTES = 2 << 30
EDGE = ["nan", "NaN", "inf", "-inf", "0", "-0", "-1", "1e-300", "5e-324", "1e300", "1e30", "1e-9", "1e9", "",
        " ", "0x10", "1_000", "abc", "1e", "9" * 400, "-1e-300", "1e-6", "1", "1.7976931348623157e308", "0.5",
        "2", "10", "100", "500000", "8000001", "9999", "-500000", "1e6", "3.5", "0.0001"]
EXPENSIVE = {"synth", "paper", "codesign", "sweep", "run"}  # valid command lines: parsed, not run
SIGNALS = ["VDM_Sensors.YawRate", "YawRate", "LCC_Command.FyfCommand", "NoSuch", "x.y.z", ""]


# -- the worker: runs command lines in this process, one per line of stdin ---------------------------------------
def worker() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (LIMIT_BYTES, LIMIT_BYTES))
    results = os.fdopen(os.dup(1), "w", buffering=1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # what a command writes past sys.stdout (C code, children) goes nowhere
    for line in sys.stdin:
        argv = json.loads(line)
        parsed_only = False
        out, err = io.StringIO(), io.StringIO()
        started = time.perf_counter()
        traceback = None
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                args = build_parser().parse_args(argv)
                if _long_by_request(args):
                    parsed_only, rc = True, 0
                else:
                    rc = cli.main(argv)
            except SystemExit as exc:
                rc = exc.code if isinstance(exc.code, int) else 1
            except BaseException as exc:  # noqa: BLE001 - what a user would see as a traceback
                rc, traceback = -1, f"{type(exc).__name__}: {str(exc)[:200]}"
        text = err.getvalue()
        results.write(json.dumps({
            "rc": rc, "traceback": traceback or ("Traceback" in text and text[-300:]) or None,
            "clean": _clean(rc, text, argv), "parsed_only": parsed_only, "seconds": time.perf_counter() - started,
            "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}) + "\n")


def _long_by_request(args: argparse.Namespace) -> bool:
    if args.command in EXPENSIVE or (args.command == "attack" and args.action == "report"):
        return True
    duration = getattr(args, "duration", None) or 0.05
    if duration > 0.2 or duration * getattr(args, "time_scale", 1.0) > 0.5:
        return True
    return getattr(args, "wait", 0.0) * getattr(args, "time_scale", 1.0) > 2.0  # an attacker listening long


def _clean(rc: int, err: str, argv: list[str]) -> bool:
    """canhil's exit statuses, and an error that is canhil's own line(s) (the trace readers report each bad line)."""
    if rc not in (0, 1, 2, 3):
        return False
    return rc == 0 or all(line.startswith("canhil") for line in err.splitlines()) and bool(err)


# -- the inputs --------------------------------------------------------------------------------------------------
class Inputs:
    """The files the invocations read: valid ones to mutate, and a folder for the mutants."""

    def __init__(self, folder: Path, rng: random.Random) -> None:
        self.folder, self.rng, self.count = folder, rng, 0
        self.dbc = default_dbc_path().read_bytes()
        self.controller = default_controller_path("lqr").read_bytes()
        self.presets = b'[mine]\nbitrate = 500000\nrestbus = true\nphasing = "random"\nseed = 3\n'
        self.keys = b'[keys]\nLCC_Command = "000102030405060708090a0b0c0d0e0f"\n'
        self.summary = b'{"bus": {"bitrate": 500000}}\n'
        self.log = folder / "loop.log"

    def path(self, suffix: str, data: bytes) -> str:
        self.count += 1
        path = self.folder / f"f{self.count}{suffix}"
        path.write_bytes(data)
        return str(path)

    def mutant(self, data: bytes) -> bytes:
        """Random bytes, an empty file, bad UTF-8, or ``data`` with bytes replaced, deleted and inserted."""
        kind = self.rng.randrange(6)
        if kind == 0:
            return self.rng.randbytes(self.rng.randrange(2000))
        if kind == 1:
            return b"" if self.rng.random() < 0.5 else b"\xff\xfe\x00"
        out = bytearray(data)
        for _ in range(self.rng.randrange(1, 8)):
            at = self.rng.randrange(len(out) + 1)
            out[at:at + self.rng.randrange(40)] = self.rng.randbytes(self.rng.randrange(12))
        return bytes(out)

    def file_for(self, option: str) -> str:
        """A bad file for an option or positional that names one."""
        table = {"--dbc": (".dbc", self.dbc), "dbc": (".dbc", self.dbc), "--controller": (".json", self.controller),
                 "--presets": (".toml", self.presets), "--secoc": (".toml", self.keys),
                 "--summary": (".json", self.summary), "log": (".log", self.log.read_bytes())}
        suffix, data = table.get(option, (".txt", b""))
        return self.path(suffix, self.mutant(data))


def fuzzed_log(rng: random.Random, lines: int) -> tuple[str, int]:
    """A candump -L log of ``lines`` lines, a third of them broken the ways real logs and users break them."""
    good = 0
    out = []
    t = 0.0
    for _ in range(lines):
        t += rng.random() * 0.002
        can_id = rng.choice(["050", "0B0", "1A0", "1A1", "123", "1F334455"])
        data = rng.randbytes(rng.randrange(9)).hex().upper()
        line = f"({t:.6f}) can0 {can_id}#{data}"
        if rng.random() < 0.33:
            broken = [f"({t:.6f}) can0 #{data}", f"({'9' * 309}.0) can0 {can_id}#{data}",
                      f"(1e20) can0 {can_id}#{data}", f"({t:.6f}) can0 {can_id}#{data}0",
                      f"({t:.6f}) can0 {can_id}{data}", f"(0.24_0912) can0 {can_id}#{data}",
                      f"(-{t:.6f}) can0 {can_id}#{data}", f"({t:.6f}) can0 463#99.1.3.A9",
                      rng.randbytes(rng.randrange(60)).decode("latin-1"),
                      f"({t:.6f}) can0 {can_id}#{'GG' * 4}", f"(nan) can0 {can_id}#{data}", ""]
            line = rng.choice(broken).replace("\n", " ")
        else:
            good += 1
            line += "\r" if rng.random() < 0.05 else ""  # CRLF line ends are candump's too
        out.append(line)
    return "\n".join(out) + "\n", good


def invocations(parser: argparse.ArgumentParser, inputs: Inputs, rng: random.Random, per_command: int
                ) -> list[list[str]]:
    """``per_command`` bad command lines for each subcommand (and action), built from its parser."""
    base = bases(inputs)
    out: list[list[str]] = []
    for command, sub in subparsers(parser):
        if command not in base:
            continue
        actions = [a for a in sub._actions if a.option_strings and a.dest != "help"]
        for _ in range(per_command):
            argv = list(base[command])
            kind = rng.randrange(7)
            action = rng.choice(actions) if actions else None
            if kind <= 2 and action is not None and action.nargs != 0:
                argv += [action.option_strings[-1], _value_for(action, inputs, rng)]
            elif kind == 3 and action is not None and action.choices:
                argv += [action.option_strings[-1], rng.choice(["nosuch", "", "-1", "ÿ", "x" * 300])]
            elif kind == 4:
                argv += [rng.choice(["--nosuch", "-x", "--", "--=1", "-"]), rng.choice(EDGE)]
            elif kind == 5 and action is not None and action.nargs != 0:
                argv.append(action.option_strings[-1])  # its value is missing
            else:
                argv = _with_bad_files(argv, inputs)
            out.append(argv)
    return out


def _value_for(action: argparse.Action, inputs: Inputs, rng: random.Random) -> str:
    option = action.option_strings[-1]
    if option in ("--dbc", "--controller", "--presets", "--secoc", "--summary"):
        return inputs.file_for(option)
    if option in ("--attack", "--vehicle-fault", "--controller-fault", "--param"):
        return rng.choice(["injection:0-1", "replay:1-0", "flood:nan-inf", "busoff:0-1:k=1e300", "nosuch:0-1",
                           "injection:-1-1e300", "drop:0.5", "drop:nan", "delay:1e300", "bitrate=1,2",
                           "bitrate=0:1e9:1000000", "mu=nan:1", "nosuch=1", "=", "x", ""])
    if option in ("--out", "--trace", "--output", "-o", "--plot"):
        return rng.choice([str(inputs.folder / "no" / "such" / "x.out"), "/", str(inputs.folder), "/dev/full"])
    return rng.choice(EDGE) if rng.random() < 0.8 else repr(rng.uniform(-1e6, 1e6))


def _with_bad_files(argv: list[str], inputs: Inputs) -> list[str]:
    """Every file of the command line replaced by a bad one (or the packaged DBC by a mutated one)."""
    out = list(argv)
    for i, arg in enumerate(out):
        if arg == str(inputs.log):
            out[i] = inputs.file_for("log")
        elif arg.endswith(".dbc"):
            out[i] = inputs.file_for("dbc")
    if out == argv:
        out += ["--dbc", inputs.file_for("--dbc")] if "--dbc" not in out else []
    return out


def bases(inputs: Inputs) -> dict[str, list[str]]:
    """A valid, quick command line for each subcommand and action, to which the bad part is added."""
    dbc, log = str(default_dbc_path()), str(inputs.log)
    virtual = ["--interface", "virtual", "--channel", "canhil-fuzz", "--max-lateness", "1"]
    return {
        "sim": ["sim", "--bus", "ideal", "--duration", "0.05"],
        "vehicle": ["vehicle", *virtual, "--bus", "ideal", "--duration", "0.05"],
        "controller": ["controller", *virtual, "--law", "lqr", "--duration", "0.05"],
        "run": ["run", "--interface", "virtual", "--channel", "canhil-fuzz"],
        "bus frame": ["bus", "frame", "123#11"],
        "bus analyze": ["bus", "analyze", dbc, "--bitrate", "500000"],
        "bus simulate": ["bus", "simulate", dbc, "--bitrate", "500000", "--duration", "0.05"],
        "trace decode": ["trace", "decode", log],
        "trace review": ["trace", "review", log],
        "trace plot": ["trace", "plot", log, "YawRate", "-o", str(inputs.folder / "p.png")],
        "synth": ["synth", "--law", "lqr"],
        "paper": ["paper", "--quick"],
        "codesign": ["codesign", "--out", str(inputs.folder / "cd")],
        "sweep": ["sweep", "--out", str(inputs.folder / "sw")],
        "attack report": ["attack", "report"],
        "attack run": ["attack", "run", "injection:0-0.05", *virtual, "--wait", "0.2"],  # no loop there
    }


# -- the parent: feeds the workers, times each invocation, counts ---------------------------------------------
class Pool:
    """Worker processes that each run one command line at a time; a hung one is killed and replaced."""

    def __init__(self, n: int) -> None:
        self.procs = [self._spawn() for _ in range(n)]
        self.peak_kb = 0

    @staticmethod
    def _spawn() -> subprocess.Popen:
        return subprocess.Popen([sys.executable, __file__, "--worker"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1,
                                cwd=tempfile.gettempdir())

    def run(self, todo: list[list[str]], on_result: Any) -> None:
        busy: dict[int, tuple[list[str], float]] = {}
        queue = list(reversed(todo))
        while queue or busy:
            for i, proc in enumerate(self.procs):
                if i not in busy and queue:
                    argv = queue.pop()
                    proc.stdin.write(json.dumps(argv) + "\n")
                    busy[i] = (argv, time.monotonic())
            ready, _, _ = select.select([self.procs[i].stdout for i in busy], [], [], 0.5)
            for i in list(busy):
                proc, (argv, started) = self.procs[i], busy[i]
                if proc.stdout in ready:
                    line = proc.stdout.readline()
                    if line:
                        result = json.loads(line)
                        self.peak_kb = max(self.peak_kb, result["maxrss_kb"])
                        on_result(argv, result)
                    else:  # the worker died (beyond the memory limit, or worse)
                        on_result(argv, {"rc": proc.wait(), "traceback": "the worker process died",
                                         "clean": False, "parsed_only": False, "seconds": 0.0, "maxrss_kb": 0})
                        self.procs[i] = self._spawn()
                    del busy[i]
                elif time.monotonic() - started > LIMIT_S:
                    proc.kill()
                    proc.wait()
                    on_result(argv, {"hang": True, "seconds": LIMIT_S})
                    self.procs[i] = self._spawn()
                    del busy[i]

    def close(self) -> None:
        for proc in self.procs:
            proc.stdin.close()
            proc.wait()
        self.peak_kb = max(self.peak_kb, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)


class Tally:
    def __init__(self) -> None:
        self.n = self.tracebacks = self.unclean = self.hangs = self.parsed_only = 0
        self.slowest = (0.0, [""])
        self.examples: list[str] = []

    def __call__(self, argv: list[str], result: dict[str, Any]) -> None:
        self.n += 1
        if result.get("hang"):
            self.hangs += 1
            self.examples.append(f"hang: canhil {' '.join(argv)}")
            return
        if result["seconds"] > self.slowest[0]:
            self.slowest = (result["seconds"], argv)
        self.parsed_only += result["parsed_only"]
        if result["traceback"]:
            self.tracebacks += 1
            self.examples.append(f"traceback: canhil {' '.join(argv)}: {result['traceback']}")
        elif not result["clean"]:
            self.unclean += 1
            self.examples.append(f"unclean (status {result['rc']}): canhil {' '.join(argv)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="20 invocations per command, 20 DBCs, a 1 000-line log")
    ap.add_argument("--per-command", type=int, default=250)
    ap.add_argument("--dbcs", type=int, default=500)
    ap.add_argument("--log-lines", type=int, default=10_000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    if a.worker:
        worker()
        return 0
    if a.quick:
        a.per_command, a.dbcs, a.log_lines = 20, 20, 1000

    rng = random.Random(a.seed)
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="canhil-fuzz-") as tmp:
        inputs = Inputs(Path(tmp), rng)
        text, good = fuzzed_log(rng, a.log_lines)
        inputs.log.write_text(text, encoding="latin-1")
        todo = invocations(build_parser(), inputs, rng, a.per_command)
        for _ in range(a.dbcs):
            path = inputs.path(".dbc", inputs.mutant(inputs.dbc))
            todo.append(["bus", "analyze", path, "--bitrate", "500000"])
            todo.append(["sim", "--bus", "ideal", "--duration", "0.05", "--dbc", path])
        log = str(inputs.log)
        todo += [["trace", "decode", log], ["trace", "decode", log, "--json-lines"], ["trace", "review", log],
                 ["trace", "review", log, "--json", "--bitrate", "500000", "--window", "1e-6"],
                 ["trace", "plot", log, "YawRate", "-o", str(Path(tmp) / "y.png")]]
        tally = Tally()
        pool = Pool(a.jobs)
        try:
            pool.run(todo, tally)
        finally:
            pool.close()
        frames, bad = _frames_read(log)
    print(host_load())
    print(f"invocations: {tally.n} ({tally.parsed_only} valid ones only parsed: long by request) of "
          f"{len(subparsers(build_parser()))} subcommands and actions, {a.dbcs} mutated DBCs twice, "
          f"a {a.log_lines}-line fuzzed log through every trace action")
    print(f"fuzzed log: {good} good lines of {a.log_lines}; the reader read {frames} frames and reported "
          f"{bad} bad lines")
    print(f"tracebacks: {tally.tracebacks}")
    print(f"unclean ends: {tally.unclean}")
    print(f"hangs (over {LIMIT_S:.0f} s): {tally.hangs}")
    print(f"slowest: {tally.slowest[0]:.2f} s (canhil {' '.join(tally.slowest[1])[:160]})")
    print(f"peak RSS of a worker: {pool.peak_kb / 1024:.0f} MB (limit {LIMIT_BYTES >> 20} MB of address space)")
    print(f"wall time: {time.monotonic() - started:.0f} s")
    for example in tally.examples[:20]:
        print(f"  {example}")
    return 1 if tally.tracebacks or tally.unclean or tally.hangs or frames != good else 0


def _frames_read(log: str) -> tuple[int, int]:
    """Frames and bad lines the trace reader finds in the fuzzed log: every good line must be a frame."""

    reader = LogReader(log)
    frames = sum(1 for _ in reader)
    return frames, reader.report.bad


if __name__ == "__main__":
    sys.exit(main())
