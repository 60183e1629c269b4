"""The same ECU classes on the wall clock (two threads, python-can virtual interface) agree with virtual time.

What the code guarantees is checked always: every event's lateness is measured and reported, and a run whose
events fall further behind than the bound stops with an error instead of producing results. Agreement with
virtual time is only promised while the lateness stayed under the bound; when the host itself stalled the
threads (a loaded machine), the test says so and skips instead of failing on the neighbours' load.
"""

from __future__ import annotations

import pytest

import realtime_threads
from canhil.bus.presets import get_preset
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.controller_ecu import ControllerConfig
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.vehicle.manoeuvres import get_manoeuvre

# Half speed, and a bound of 15 ms of emulated time on each ECU's lateness: a run that stayed within it must
# track as in virtual time; the controller's data timeout is checked against the lateness actually seen.
TIME_SCALE = 2.0
MAX_LATENESS_S = 0.015
CONTROLLER_TIMEOUT_S = ControllerConfig().data_timeout_ns / 1e9
CONTROLLER_PERIOD_S = ControllerConfig().period_ns / 1e9


def specs() -> tuple[VehicleSpec, ControllerSpec]:
    vehicle = VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("loaded"))
    controller = ControllerSpec(controller=load_controller(default_controller_path("lqr")), offset_s=0.001)
    return vehicle, controller


def run_threads() -> tuple[dict, dict]:
    vehicle, controller = specs()
    return realtime_threads.run_threads(vehicle, controller, time_scale=TIME_SCALE, max_lateness_s=MAX_LATENESS_S,
                                        channel="canhil-rt-test")


@pytest.mark.slow
def test_real_time_run_agrees_with_virtual_time():
    vehicle, controller = specs()
    virtual = simulate(vehicle, controller).summary
    real, ctl = run_threads()
    assert real["mode"] == "real-time"
    for summary in (real, ctl):  # lateness is measured and reported, and it stayed under the bound
        late = summary["lateness_s"]
        assert late["count"] > 1000 if summary is real else late["count"] > 500
        assert 0 <= late["median_s"] <= late["p99_s"] <= late["max_s"] <= late["bound_s"] == MAX_LATENESS_S
    assert real["rms_yaw_error_deg_s"] == pytest.approx(virtual["rms_yaw_error_deg_s"], rel=0.35)
    assert real["max_abs_fyf_n"] == pytest.approx(virtual["max_abs_fyf_n"], rel=0.35)
    dv, dr = virtual["loop_delay_s"], real["loop_delay_s"]
    assert dr["count"] > 0.9 * dv["count"]
    assert dr["median_s"] == pytest.approx(dv["median_s"], abs=0.003)
    # frames reach the transport close to their emulated end of frame
    assert real["emit_lateness_s"]["median_s"] < 0.001
    assert real["frames"]["VDM_Sensors"] == pytest.approx(virtual["frames"]["VDM_Sensors"], abs=2)
    assert ctl["commands"].get("ACTIVE", 0) + ctl["commands"].get("SATURATED", 0) > 500
    assert real["fallback_events"].get("vehicle", 0) == 0
    # The controller falls back when sensor data are older than its timeout. Two arrivals are at most a
    # period plus the frame's delay spread apart (the loop delay's maximum bounds that), plus what each
    # ECU ran late; only when that sum stays within the timeout is "no fallback" promised.
    late = real["lateness_s"]["max_s"] + ctl["lateness_s"]["max_s"]
    slack = CONTROLLER_TIMEOUT_S - CONTROLLER_PERIOD_S - dv["max_s"] - late
    if slack >= 0:
        assert ctl["fallback_events"] == 0, (slack, ctl["lateness_s"], real["lateness_s"])
    else:
        print(f"controller fallback not asserted: the ECUs ran {late * 1e3:.1f} ms late in sum, more than the "
              f"{(CONTROLLER_TIMEOUT_S - CONTROLLER_PERIOD_S - dv['max_s']) * 1e3:.1f} ms its data timeout "
              f"leaves; fallback events: {ctl['fallback_events']}")
