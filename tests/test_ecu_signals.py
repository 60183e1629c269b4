"""SIGINT/SIGTERM stop a real-time ECU process cleanly (exit 0, summary written, trace complete and parseable)
and promptly: within a second of the signal whatever the run is doing, on a busy host too.

The stop does not wait for the run's own pacing: the real-time clock's waits are sliced (50 ms at most) and
look at the stop request after each slice, the loop looks at it before each event, and once the summary is
written the process skips the interpreter's teardown. Interpreter start-up is not part of the second: the
signals are sent once the ECU is on the bus (its ready file), except where a signal during start-up is tested.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from canhil.trace.reader import LogReader

STOP_WITHIN_S = 1.0


def start(tmp_path: Path, role: str, *extra: str, lateness: str = "1") -> subprocess.Popen:
    """The ECU on the virtual bus, once it is ready; a second of lateness is allowed, the most there is: the
    host's load may delay the run, but should not stop it before the signal (if it does, the test skips)."""
    name = role.replace(" ", "-")
    ready = tmp_path / f"{name}.ready"
    proc = subprocess.Popen([sys.executable, "-m", "canhil", *role.split(), "--interface", "virtual", "--channel",
                             f"canhil-signal-{name}-{tmp_path.name}", "--ready-file", str(ready),
                             "--summary", str(tmp_path / f"{name}.json"),
                             "--max-lateness", lateness, *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not ready.exists():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the ECU did not come up"
        time.sleep(0.05)
    return proc


def assert_ended_cleanly(proc: subprocess.Popen, rc: int | None = None) -> None:
    """Exit 0; unless the host stalled the ECU beyond its lateness bound first, which it says, and the test
    skips: the ECU did what it must, and the signal found nothing left to stop."""
    rc = proc.wait(30) if rc is None else rc
    err = proc.stderr.read()
    if rc == 1 and "real time fell behind" in err:
        pytest.skip(f"the host stalled the ECU before the signal: {err.strip()}")
    assert rc == 0, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_vehicle_stops_cleanly_on_a_signal_with_its_trace_complete(tmp_path, sig):
    trace = tmp_path / "wire.log"
    proc = start(tmp_path, "vehicle", "--bus", "loaded", "--duration", "60", "--trace", str(trace))
    time.sleep(1.5)
    proc.send_signal(sig)
    assert_ended_cleanly(proc)
    summary = json.loads((tmp_path / "vehicle.json").read_text())
    assert 1.0 < summary["duration_s"] < 30
    reader = LogReader(trace)
    frames = sum(1 for _ in reader)
    assert reader.report.bad == 0 and not reader.report.truncated
    assert frames == sum(summary["frames"].values()) > 500  # every frame on the emulated wire is logged
    assert summary["fallback_events"]["vehicle"] == 0  # no controller: it never left the driver's steering


def test_controller_stops_cleanly_on_sigterm_with_its_summary(tmp_path):
    proc = start(tmp_path, "controller", "--law", "hinf")
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    assert_ended_cleanly(proc)
    summary = json.loads((tmp_path / "controller.json").read_text())
    assert summary["status"] == "INIT" and summary["commands"]["INIT"] >= 20  # no sensors: INIT commands


def runqueue_wait_s(pid: int) -> float | None:
    """How long the process's main thread has waited for a CPU while runnable (the kernel's schedstat)."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return None


class StopTimer:
    """The wall time from a signal to the exit, and how much of it the host kept the processes waiting for a
    CPU (run-queue wait of the process and its children: they stop side by side, so the longest counts)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        self.pids = [int(p) for p in children.read_text().split()] if children.exists() else []
        self.waits = {pid: runqueue_wait_s(pid) or 0.0 for pid in [proc.pid, *self.pids]}
        self.last = dict(self.waits)
        self.ended = threading.Event()

    def signal(self, sig: signal.Signals) -> tuple[int, float, float]:
        """Send ``sig``; return the exit status, the wall time to the exit and the part spent waiting for a CPU."""
        sampler = threading.Thread(target=self._sample, daemon=True)
        guard = threading.Timer(30, self.proc.kill)  # a signal that was lost fails the test (status -9), no hang
        sent = time.monotonic()
        self.proc.send_signal(sig)
        sampler.start()
        guard.start()
        os.waitid(os.P_PID, self.proc.pid, os.WEXITED | os.WNOWAIT)  # ended, not yet reaped: stats readable
        guard.cancel()
        elapsed = time.monotonic() - sent
        self.ended.set()
        self.last[self.proc.pid] = runqueue_wait_s(self.proc.pid) or self.last[self.proc.pid]
        rc = self.proc.wait()
        sampler.join()
        own = self.last[self.proc.pid] - self.waits[self.proc.pid]
        children = max((self.last[pid] - self.waits[pid] for pid in self.pids), default=0.0)
        return rc, elapsed, min(elapsed, own + children)

    def _sample(self) -> None:
        while not self.ended.is_set():  # not proc.poll(): that would reap the process before its stats are read
            for pid in self.pids:
                wait = runqueue_wait_s(pid)
                if wait is not None:
                    self.last[pid] = wait
            time.sleep(0.005)


def assert_stopped_promptly(what: str, elapsed: float, waited: float) -> None:
    """Under a second from the signal to the exit; on a host so loaded that it kept the processes waiting for
    a CPU, under a second of the time they had one (printed), since no code can run while it is not run."""
    print(f"{what}: signal to exit {elapsed:.3f} s ({waited:.3f} s of it waiting for a CPU)")
    if elapsed >= STOP_WITHIN_S:
        assert elapsed - waited < STOP_WITHIN_S, f"{what}: {elapsed:.3f} s, {waited:.3f} s waiting for a CPU"
        print(f"{what}: the host kept it waiting for a CPU; {elapsed - waited:.3f} s without that")


# (role, options, seconds after the ECU is ready): at once, mid-run, and with events ten seconds of wall time
# apart (--time-scale 1000), where a stop that waited for the next event would take ten seconds
STATES = [
    ("vehicle", ["--bus", "loaded", "--duration", "600"], 0.0),
    ("vehicle", ["--bus", "loaded", "--duration", "600", "--busy-wait"], 1.0),
    ("vehicle", ["--bus", "ideal", "--duration", "600", "--time-scale", "1000"], 1.0),
    ("controller", ["--law", "lqr"], 1.0),
    ("controller", ["--law", "lqr", "--time-scale", "1000"], 1.0),
    ("attack run", ["injection:100-200"], 1.0),  # an attacker waiting for a command to sniff
]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.parametrize("role,options,after_s", STATES)
def test_a_signal_ends_a_real_time_ecu_within_a_second_whatever_it_is_doing(tmp_path, sig, role, options,
                                                                            after_s):
    proc = start(tmp_path, role, *options)
    time.sleep(after_s)
    rc, elapsed, waited = StopTimer(proc).signal(sig)
    assert_ended_cleanly(proc, rc)
    assert (tmp_path / f"{role.replace(' ', '-')}.json").exists()
    assert_stopped_promptly(f"canhil {role} {' '.join(options)}, {sig.name}", elapsed, waited)


def test_a_signal_during_start_up_ends_the_process_without_a_traceback():
    proc = subprocess.Popen([sys.executable, "-m", "canhil", "controller", "--interface", "virtual", "--channel",
                             "canhil-signal-start-up", "--law", "lqr"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    maps = Path(f"/proc/{proc.pid}/maps")
    while proc.poll() is None and "_core" not in maps.read_text():  # past the interpreter's own start-up:
        assert time.monotonic() < deadline  # importing canhil's modules (its C core among the first)
        time.sleep(0.005)
    rc, elapsed, waited = StopTimer(proc).signal(signal.SIGINT)
    err = proc.stderr.read()
    # 130: canhil's KeyboardInterrupt; -SIGINT: the interpreter's own exit on a signal it had not yet handed on
    assert rc in (0, 130, -signal.SIGINT) and "Traceback" not in err, err
    assert_stopped_promptly(f"canhil controller starting up, SIGINT (status {rc})", elapsed, waited)


RUN_TWO = """
import os
from canhil.ecu.processes import run_two_processes
transport = ["--interface", "virtual", "--channel", "canhil-signal-run", "--max-lateness", "1"]
try:
    run_two_processes([*transport, "--bus", "loaded", "--duration", "600", "--law", "lqr"],
                      [*transport, "--law", "lqr"])
except KeyboardInterrupt:
    pass
os._exit(0)  # as canhil run does once it has printed the summary
"""


def test_a_signal_ends_both_processes_of_canhil_run_within_a_second():
    """``canhil run`` forwards the signal to both ECUs and ends once both have (its own exit is immediate)."""
    proc = subprocess.Popen([sys.executable, "-c", RUN_TWO], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    deadline = time.monotonic() + 60
    while len(children.read_text().split()) < 2:  # the vehicle starts once the controller is ready
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.05)
    time.sleep(3.0)  # both are on the bus and running
    rc, elapsed, waited = StopTimer(proc).signal(signal.SIGTERM)
    assert rc == 0 and "Traceback" not in proc.stderr.read()
    assert_stopped_promptly("canhil run's two ECU processes, SIGTERM", elapsed, waited)


def test_the_commands_that_record_a_signal_while_loading_are_the_real_time_ecus():
    """``ECU_COMMANDS`` is known before any subcommand is imported; it must name exactly the modules that
    end at once after their summary (``EXIT_AT_ONCE``), or a new ECU command would lose an early signal."""
    from canhil import cli

    ecus = set()
    for mod in cli._subcommand_modules():
        marked = getattr(mod, "EXIT_AT_ONCE", False)
        ecus |= {(mod.COMMAND,)} if marked is True else {(mod.COMMAND, action) for action in marked or ()}
    assert ecus == cli.ECU_COMMANDS
    for line in ecus:  # and exactly those command lines end at once
        extra = {("attack", "run"): ["injection:1-2"], ("controller",): ["--law", "hinf"]}.get(line, [])
        assert cli._parse([*line, *extra, "--interface", "virtual", "--channel", "c"])._exit_at_once is True, line
    assert cli._parse(["attack", "report"])._exit_at_once is False
    assert cli._parse(["sim"])._exit_at_once is False
