"""--realtime: what the OS grants is really set, what it refuses is named in one line and the run goes on."""

from __future__ import annotations

import ast
import json
import os
import struct
import subprocess
import sys
import threading
from pathlib import Path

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
    monkeypatch.setattr(realtime.os, "open", lambda *a: refuse())  # as a user who may not open the PM QoS file
    s = realtime.enter_realtime(cpu=min(os.sched_getaffinity(0)))
    assert s.applied == ()
    line = s.message()
    assert "\n" not in line and "running without" in line
    assert "SCHED_FIFO priority 50 (Operation not permitted)" in line
    assert "memory lock (Operation not permitted)" in line and "CPU" in line
    assert f"CPU wake-up latency request (Operation not permitted: {realtime.PM_QOS_PATH})" in line


def open_fds(path: Path) -> int:
    """How many descriptors of this process are open on ``path``."""
    fds = Path("/proc/self/fd")
    return sum(1 for fd in fds.iterdir() if os.path.realpath(fd) == str(path.resolve()))


@pytest.fixture
def pm_qos_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A file in place of /dev/cpu_dma_latency: what the mode writes there and how long it keeps it open."""
    path = tmp_path / "cpu_dma_latency"
    path.write_bytes(b"")
    monkeypatch.setattr(realtime, "PM_QOS_PATH", str(path))
    return path


def test_the_wake_up_latency_request_is_zero_and_held_while_the_mode_lasts(pm_qos_file: Path) -> None:
    def run() -> None:
        with realtime.realtime_mode() as s:
            inside.append((s.applied, open_fds(pm_qos_file), pm_qos_file.read_bytes()))

    inside: list = []
    th = threading.Thread(target=run)  # the mode changes the thread's scheduling: not the test's own thread
    th.start()
    th.join()
    applied, held, written = inside[0]
    assert realtime.WAKE_LATENCY in applied
    assert held == 1 and written == struct.pack("=i", 0)  # the kernel reads a native 32-bit int of µs
    assert open_fds(pm_qos_file) == 0  # closed when the mode ended: the request is withdrawn


def test_the_ecu_threads_of_a_process_share_one_request_until_the_last_leaves(pm_qos_file: Path) -> None:
    first_in, second_in, first_out, second_out = (threading.Event() for _ in range(4))
    seen: dict[str, int] = {}

    def first() -> None:
        with realtime.realtime_mode():
            first_in.set()
            second_in.wait(10)
            seen["both in"] = open_fds(pm_qos_file)
        first_out.set()

    def second() -> None:
        first_in.wait(10)
        with realtime.realtime_mode():
            second_in.set()
            first_out.wait(10)
            seen["first left"] = open_fds(pm_qos_file)
        second_out.set()

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(20)
    assert second_out.is_set()
    assert seen == {"both in": 1, "first left": 1}
    assert open_fds(pm_qos_file) == 0


@pytest.mark.parametrize("path, reason", [("/nonexistent/cpu_dma_latency", "No such file or directory"),
                                          ("/dev/full", "No space left on device")])
def test_a_refused_request_is_named_and_leaves_nothing_open(monkeypatch: pytest.MonkeyPatch, path: str,
                                                             reason: str) -> None:
    def run() -> None:
        with realtime.realtime_mode() as s:
            out.append((s, open_fds(Path(path))))

    monkeypatch.setattr(realtime, "PM_QOS_PATH", path)
    out: list = []
    th = threading.Thread(target=run)
    th.start()
    th.join()
    settings, held = out[0]
    assert realtime.WAKE_LATENCY not in settings.applied
    assert f"CPU wake-up latency request ({reason}: {path})" in settings.refused
    assert held == 0  # a file opened but not written (/dev/full) is closed again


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


def test_the_vehicle_ecu_says_and_records_its_real_time_mode(tmp_path, capsys, pm_qos_file: Path) -> None:
    from canhil.cli import main

    summary = tmp_path / "vehicle.json"
    assert main(["vehicle", "--interface", "virtual", "--channel", f"rt-{os.getpid()}", "--duration", "0.2",
                 "--realtime", "--summary", str(summary)]) == 0
    recorded = json.loads(summary.read_text())["realtime"]
    said = [line for line in capsys.readouterr().err.splitlines() if "real-time:" in line]
    assert len(said) == 1 and recorded["applied"] + recorded["refused"]
    for item in recorded["applied"]:
        assert item in said[0]
    assert realtime.WAKE_LATENCY in recorded["applied"]
    assert pm_qos_file.read_bytes() == struct.pack("=i", 0) and open_fds(pm_qos_file) == 0
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # left again when the run ended
