"""What every speed benchmark prints: one row per figure with its anchor and thresholds, and the host load.

The host is usually shared, so figures are the best of a few runs (or CPU time where a figure is one process),
and every report says how loaded the machine was while it measured.
"""

from __future__ import annotations

import compileall
import os
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path

import canhil

_SCRIPT = Path(sys.executable).with_name("canhil")
CANHIL = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "canhil"]  # the installed command


def host_load() -> str:
    """The host (its CPU, OS and Python; not its name), its load and the date: a figure means something only
    beside the machine and the day it was measured on."""
    one, five, fifteen = os.getloadavg()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"host: {_cpu_model()}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, Python "
            f"{platform.python_version()}; load average {one:.2f} {five:.2f} {fifteen:.2f}; {when}")


def _cpu_model() -> str:
    """The processor's name as Linux reports it, else what Python knows of the machine."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def verdict(value: float, required: float, goal: float, *, lower_is_better: bool = False) -> str:
    def ok(threshold: float) -> bool:
        return value <= threshold if lower_is_better else value >= threshold

    return "meets the goal" if ok(goal) else "meets the requirement" if ok(required) else "MISSES the requirement"


def row(figure: str, measured: str, anchor: str, required: str, goal: str, verdict_text: str) -> None:
    print(f"{figure}: {measured} | anchor: {anchor} | required {required}, goal {goal} | {verdict_text}")


def run_child(args: Sequence[str], *, cwd: Path | None = None) -> tuple[float, float, str]:
    """(wall s, CPU s of the child, stdout) of one run of a command; a failure stops the benchmark."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    p = subprocess.run(list(args), capture_output=True, text=True, cwd=cwd)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({p.returncode}): {p.stderr.strip()[-500:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, p.stdout


def best_child(args: Sequence[str], repeat: int, *, cwd: Path | None = None) -> tuple[float, float, str]:
    """The fastest wall time and the least CPU time over ``repeat`` runs, and the last output."""
    runs = [run_child(args, cwd=cwd) for _ in range(repeat)]
    return min(r[0] for r in runs), min(r[1] for r in runs), runs[-1][2]


def compile_bytecode() -> None:
    """Write canhil's bytecode first, as installing a wheel does: a start-up figure is canhil's own, not that of
    compiling its source, which an environment with ``PYTHONDONTWRITEBYTECODE`` would repeat on every start."""
    compileall.compile_dir(Path(canhil.__file__).parent, quiet=1)
