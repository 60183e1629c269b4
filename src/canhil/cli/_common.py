"""Small helpers shared by the subcommand modules: output as a table or as JSON, typed option ranges."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from canhil.bus.units import MAX_BITRATE, MIN_BITRATE
from canhil.files import write_text  # noqa: F401 - the one writer, for the subcommands
from canhil.secure.keys import KeyFile, load_key_file


def print_json(obj: Any) -> None:
    json.dump(obj, sys.stdout, indent=2, sort_keys=False, default=_jsonable)
    sys.stdout.write("\n")


def _jsonable(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "__float__"):
        return float(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_key_file(path: Any, command: str, *, warn: bool = True) -> KeyFile:
    """A key file, read once, with one line of warning on stderr when others may read it (``warn``)."""
    keys = load_key_file(path)
    exposure = keys.exposure()
    if exposure is not None and warn:
        print(f"canhil {command}: warning: {exposure}", file=sys.stderr)
    return keys


def format_table(rows: Iterable[Mapping[str, Any]], columns: Sequence[str]) -> str:
    """A plain, aligned text table; floats get 6 significant digits."""

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.6g}"
        return "" if v is None else str(v)

    body = [[cell(r.get(c)) for c in columns] for r in rows]
    widths = [max([len(c)] + [len(b[i]) for b in body]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(b, widths)).rstrip() for b in body]
    return "\n".join(lines)


def number(low: float, high: float, *, integer: bool = False, low_open: bool = False, unit: str = "s"
           ) -> Callable[[str], Any]:
    """argparse type: a finite number in [low, high] (``low_open``: above ``low``), whole if ``integer``.

    Every numeric option has a range that means something, checked where it is parsed, so that no value
    reaches the code that would overflow, hang or allocate per step on it (1e300 s, 1e-300 s, nan)."""
    unit_text = f" {unit}" if unit else ""
    span = f"{'above' if low_open else 'from'} {low:g} to {high:g}{unit_text}"

    def parse(text: str) -> Any:
        try:
            value: Any = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a {'whole number' if integer else 'number'}: {text!r}") from None
        if (not integer and not math.isfinite(value)) or not low <= value <= high or (low_open and value == low):
            raise argparse.ArgumentTypeError(f"must be {span}: {text!r}")
        return value

    return parse


# The ranges of the options (reasons next to each). Durations count emulated time.
MIN_DURATION_S, MAX_DURATION_S = 0.001, 86_400.0  # the plant's 1 ms grid .. a day (statistics use flat memory)
MIN_PERIOD_S, MAX_PERIOD_S = 1e-4, 10.0  # task periods: 10 000 activations per second at most
MIN_WINDOW_S = 1e-6  # load windows: a microsecond (a bit at 1 Mbit/s); at most the run's duration

bitrate = number(MIN_BITRATE, MAX_BITRATE, integer=True, unit="bit/s")
duration = number(MIN_DURATION_S, MAX_DURATION_S)
period = number(MIN_PERIOD_S, MAX_PERIOD_S)
window = number(MIN_WINDOW_S, MAX_DURATION_S)
offset = number(0.0, MAX_PERIOD_S)  # a task's phase after the ECU's start
jitter_us = number(0.0, 1e6 * MAX_PERIOD_S, unit="µs")  # below each message's period, checked with the DBC
time_scale = number(0.001, 1000.0, unit="")  # 1000 times faster .. slower than real time
max_lateness = number(1e-6, 1.0)  # 100 controller periods; more makes the work behind one late event too long
probability = number(0.0, 1.0, unit="")
friction = number(0.0, 2.0, low_open=True, unit="")  # road friction coefficient mu
seed = number(0, 2**63 - 1, integer=True, unit="")
jobs = number(1, 64, integer=True, unit="")  # worker processes (and never more than there are runs)
samples = number(1, 1_000_000, integer=True, unit="")  # Monte-Carlo points: each is a run, kept in one table
safety = number(1.0, 10.0, unit="")  # design for F x the worst-case delay: F < 1 does not cover it
force = number(0.0, 1e6, low_open=True, unit="N")  # a force limit: above zero, and 1 MN is beyond any tyre


def subparsers(parser: argparse.ArgumentParser, prefix: str = "") -> list[tuple[str, argparse.ArgumentParser]]:
    """Every subcommand and action of ``parser`` with its name ("bus simulate"): what the fuzzers walk."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += [(f"{prefix}{name}", sub), *subparsers(sub, f"{prefix}{name} ")]
    return out


def add_plant(p: argparse.ArgumentParser, what: str = "the vehicle model") -> None:
    p.add_argument("--plant", default="st", metavar="KIND",
                   help=f"{what}: st (single track, the design's, default), mb (the CommonRoad multi-body model of "
                        "the paper's car), mb:SET (a CommonRoad car: ford-escort, bmw-320i, vw-vanagon) or FILE.fmu (a "
                        "co-simulation FMU, FMI 2.0/3.0)")
    p.add_argument("--plant-map", type=Path, metavar="FILE.toml",
                   help="how the plant FMU's variables map to canhil's plant inputs and outputs (default: by name)")
