"""SIGINT/SIGTERM stop a real-time ECU process cleanly: exit 0, summary written, trace complete and parseable."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from canhil.trace.reader import LogReader


def start(tmp_path: Path, role: str, *extra: str) -> subprocess.Popen:
    ready = tmp_path / f"{role}.ready"
    proc = subprocess.Popen([sys.executable, "-m", "canhil", role, "--interface", "virtual", "--channel",
                             f"canhil-signal-{role}", "--ready-file", str(ready),
                             "--summary", str(tmp_path / f"{role}.json"),
                             "--max-lateness", "0.25", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not ready.exists():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the ECU did not come up"
        time.sleep(0.05)
    return proc


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_vehicle_stops_cleanly_on_a_signal_with_its_trace_complete(tmp_path, sig):
    trace = tmp_path / "wire.log"
    proc = start(tmp_path, "vehicle", "--bus", "loaded", "--duration", "60", "--trace", str(trace))
    time.sleep(1.5)
    proc.send_signal(sig)
    assert proc.wait(30) == 0, proc.stderr.read()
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
    assert proc.wait(30) == 0, proc.stderr.read()
    summary = json.loads((tmp_path / "controller.json").read_text())
    assert summary["status"] == "INIT" and summary["commands"]["INIT"] >= 20  # no sensors: INIT commands
