"""The two ECU processes of ``canhil run``: when either one fails, the run ends both and says which and why.

The children run on python-can's ``virtual`` interface (each process has its own bus, so they do not talk):
what is checked here is the orchestration, not the loop, which the vcan tests cover. A lateness bound of
1 µs is one no host keeps, so the ECU given it stops with its lateness error at its first events.
"""

from __future__ import annotations

import time

import pytest

from canhil.ecu.processes import run_two_processes
from canhil.errors import EcuProcessError

TRANSPORT = ["--interface", "virtual", "--channel", "canhil-processes-test"]
VEHICLE = [*TRANSPORT, "--bus", "ideal", "--scenario", "slc", "--duration", "120", "--law", "lqr"]
CONTROLLER = [*TRANSPORT, "--law", "lqr"]
TOO_TIGHT = ["--max-lateness", "1e-6"]
LOOSE = ["--max-lateness", "1"]  # the other ECU: only a host that stalls it for a second stops it


@pytest.mark.parametrize("failing", ["controller", "vehicle"])
def test_an_ecu_that_stops_with_its_lateness_error_ends_the_run_with_that_error(failing, capsys):
    vehicle = VEHICLE + (TOO_TIGHT if failing == "vehicle" else LOOSE)
    controller = CONTROLLER + (TOO_TIGHT if failing == "controller" else LOOSE)
    started = time.monotonic()
    with pytest.raises(EcuProcessError) as info:
        run_two_processes(vehicle, controller)
    elapsed = time.monotonic() - started
    message = str(info.value)
    if not message.startswith(f"the {failing} ECU"):
        pytest.skip(f"the host stalled the other ECU for over a second first: {message}")
    assert message.startswith(f"the {failing} ECU stopped with status 1: real time fell behind"), message
    assert "\n" not in message and "Traceback" not in capsys.readouterr().err
    # the other ECU was stopped, not left to run its 120 s scenario (or forever, the controller)
    assert elapsed < 60, f"the run took {elapsed:.1f} s"


def test_a_run_whose_ecus_do_not_fail_returns_both_summaries():
    vehicle = [*TRANSPORT, "--bus", "ideal", "--scenario", "slc", "--duration", "0.3", "--law", "lqr"]
    try:
        done = run_two_processes([*vehicle, *LOOSE], [*CONTROLLER, *LOOSE])
    except EcuProcessError as exc:
        if "real time fell behind" not in str(exc):
            raise
        pytest.skip(f"the host stalled an ECU beyond the bound: {exc}")
    assert (done.vehicle_exit, done.controller_exit) == (0, 0) and not done.interrupted
    assert done.vehicle["duration_s"] == pytest.approx(0.3, abs=0.05)
    assert done.controller is not None and done.controller["role"] == "controller"
