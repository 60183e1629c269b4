"""--realtime: what the OS grants is really set, what it refuses is named in one line and the run goes on."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys

import pytest

from canhil.clock import realtime
from canhil.errors import InputError

CHILD = """
import os
from canhil.clock.realtime import enter_realtime
s = enter_realtime(7, cpu={cpu})
print(repr(s.applied))
print(os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority, sorted(os.sched_getaffinity(0)))
"""


def test_what_is_reported_as_applied_is_in_force() -> None:
    cpu = max(os.sched_getaffinity(0))
    out = subprocess.run([sys.executable, "-c", CHILD.format(cpu=cpu)], capture_output=True, text=True, check=True)
    applied_line, state_line = out.stdout.strip().splitlines()
    applied = ast.literal_eval(applied_line)
    fifo, prio, cpus = state_line.split(" ", 2)
    assert ("SCHED_FIFO priority 7" in applied) == (fifo == "True")
    if fifo == "True":
        assert prio == "7"
    assert f"CPU {cpu}" in applied and cpus == f"[{cpu}]"


def test_refusals_are_named_and_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    monkeypatch.setattr(realtime.ctypes, "CDLL", lambda *a, **k: type("L", (), {"mlockall": lambda self, f: -1})())
    monkeypatch.setattr(realtime.ctypes, "get_errno", lambda: 1)
    s = realtime.enter_realtime(cpu=min(os.sched_getaffinity(0)))
    assert s.applied == ()
    line = s.message()
    assert "\n" not in line and "running without" in line
    assert "SCHED_FIFO priority 50 (Operation not permitted)" in line
    assert "memory lock (Operation not permitted)" in line and "CPU" in line


@pytest.mark.parametrize("kwargs", [dict(priority=0), dict(priority=100), dict(cpu=4096)])
def test_bad_settings_are_input_errors(kwargs: dict) -> None:
    with pytest.raises(InputError):
        realtime.enter_realtime(**kwargs)


def test_the_two_ecus_get_different_cpus_where_there_are_two() -> None:
    allowed = os.sched_getaffinity(0)
    vehicle, controller = realtime.default_cpu("vehicle"), realtime.default_cpu("controller")
    assert {vehicle, controller} <= allowed
    assert (vehicle != controller) == (len(allowed) > 1)


RESTORE = """
import os
from canhil.clock.realtime import realtime_mode
before = os.sched_getscheduler(0), os.sched_getaffinity(0)
with realtime_mode(3, cpu=min(os.sched_getaffinity(0))) as s:
    inside = os.sched_getscheduler(0), os.sched_getaffinity(0)
print(s.applied != (), inside != before, (os.sched_getscheduler(0), os.sched_getaffinity(0)) == before)
"""


def test_the_mode_is_left_when_the_run_ends() -> None:
    out = subprocess.run([sys.executable, "-c", RESTORE], capture_output=True, text=True, check=True).stdout.split()
    applied, changed, restored = out
    assert restored == "True"
    assert changed == applied  # whatever was set was in force inside the block


def test_the_vehicle_ecu_says_and_records_its_real_time_mode(tmp_path, capsys) -> None:
    from canhil.cli import main

    summary = tmp_path / "vehicle.json"
    assert main(["vehicle", "--interface", "virtual", "--channel", f"rt-{os.getpid()}", "--duration", "0.2",
                 "--realtime", "--summary", str(summary)]) == 0
    recorded = json.loads(summary.read_text())["realtime"]
    said = [line for line in capsys.readouterr().err.splitlines() if "real-time:" in line]
    assert len(said) == 1 and recorded["applied"] + recorded["refused"]
    for item in recorded["applied"]:
        assert item in said[0]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # left again when the run ended
