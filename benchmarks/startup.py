"""Start-up time of the commands a HIL bench calls most: ``canhil sim``, ``canhil bus``, ``canhil trace``.

Each command is run as a fresh process doing almost nothing (a 1 ms simulation, one frame, a two-line log),
so its time is the start-up: interpreter, imports, DBC and codecs, argument parsing. Anchor: the bare
interpreter (``python -c pass``) measured in the same run. Required < 0.12 s of CPU per command (CPU time,
since the host is shared; the fastest wall time of the runs is printed beside it).

Run: python benchmarks/startup.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from _report import CANHIL, best_child, compile_bytecode, host_load, row, verdict

REQUIRED = GOAL = 0.12  # s; start-up has one threshold, no separate goal
LOG = "(0.000656) can0 050#32E5DFAE\n(0.001560) can0 0B0#C34C2D6B53C49642\n"  # two frames of the packaged DBC


def commands(log: Path) -> dict[str, list[str]]:
    return {
        "sim": [*CANHIL, "sim", "--scenario", "dlc", "--bus", "loaded", "--duration", "0.001"],
        "bus": [*CANHIL, "bus", "frame", "044#2A366C2BBA"],
        "trace": [*CANHIL, "trace", "decode", str(log)],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (CI)")
    ap.add_argument("--repeat", type=int, default=7, help="runs per command (best kept)")
    args = ap.parse_args()
    repeat = 3 if args.quick else args.repeat
    print(host_load())
    compile_bytecode()
    bare_wall, bare_cpu, _ = best_child([sys.executable, "-c", "pass"], repeat)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "two.log"
        log.write_text(LOG)
        for name, cmd in commands(log).items():
            wall, cpu, _ = best_child(cmd, repeat)
            row(f"start-up of canhil {name}", f"{cpu:.3f} s CPU ({wall:.3f} s wall, best of {repeat})",
                f"bare interpreter {bare_cpu:.3f} s CPU", f"< {REQUIRED:g} s", f"< {GOAL:g} s",
                verdict(cpu, REQUIRED, GOAL, lower_is_better=True))
    print(host_load())


if __name__ == "__main__":
    main()
