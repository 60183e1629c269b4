"""Every benchmark runs in CI in its ``--quick`` mode: a figure may miss its goal, the script may not crash or
hang, and it says on which host and day it measured. The fuzz benchmark must also find nothing: no traceback,
no unclean end, no hang.

Each script runs as a subprocess, as a user runs it, with a time limit far above what its quick mode takes
(all of them together: about a minute of CPU, 3.5 minutes of wall time on a busy shared 2-core host)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).resolve().parents[1] / "benchmarks").glob("[!_]*.py"))
LIMIT_S = 300  # a quick run takes seconds to a minute even on a loaded host: this is a hang


def test_the_benchmarks_are_all_here():
    assert len(BENCHMARKS) >= 10 and all(p.stem.isidentifier() for p in BENCHMARKS)


@pytest.mark.slow
@pytest.mark.parametrize("script", BENCHMARKS, ids=lambda p: p.stem)
def test_a_benchmark_runs_quick_to_its_end_and_dates_its_figures(script: Path):
    try:
        p = subprocess.run([sys.executable, str(script), "--quick"], capture_output=True, text=True,
                           timeout=LIMIT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{script.name} --quick did not end within {LIMIT_S} s")
    assert p.returncode == 0 and "Traceback" not in p.stderr, f"{script.name}: {p.stderr[-2000:]}"
    assert re.search(r"^host: .+ CPUs.*load average .+ \d{4}-\d\d-\d\d \d\d:\d\d UTC", p.stdout, re.M), p.stdout[:500]
    if script.stem == "fuzz_cli":
        for finding in ("tracebacks", "unclean ends", r"hangs \(over \d+ s\)"):
            assert re.search(rf"^{finding}: 0$", p.stdout, re.M), p.stdout
