"""The same ECU classes on the wall clock (two threads, python-can virtual interface) agree with virtual time."""

from __future__ import annotations

import threading
import time

import pytest

from canhil.clock import RealTimeClock
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.presets import get_preset
from canhil.ecu.runner import ControllerSpec, VehicleSpec, run_realtime, simulate
from canhil.vehicle.manoeuvres import get_manoeuvre

# Half speed: the host this runs on stalls a busy loop for up to ~50 ms now and then, and a stall during the
# manoeuvre costs a fallback; the comparison is of medians and of RMS/peak within 35 %.
TIME_SCALE = 2.0


def specs() -> tuple[VehicleSpec, ControllerSpec]:
    vehicle = VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("loaded"))
    controller = ControllerSpec(controller=load_controller(default_controller_path("lqr")), offset_s=0.001)
    return vehicle, controller


def run_threads() -> tuple[dict, dict]:
    vehicle, controller = specs()
    origin = time.perf_counter_ns() + 300_000_000  # both clocks start together, once both threads are up
    stop = threading.Event()
    out: dict[str, dict] = {}

    def controller_thread() -> None:
        out["controller"] = run_realtime("controller", "virtual", "canhil-rt-test", controller, stop=stop,
                                         clock=RealTimeClock(TIME_SCALE, origin_ns=origin))

    th = threading.Thread(target=controller_thread)
    th.start()
    try:
        out["vehicle"] = run_realtime("vehicle", "virtual", "canhil-rt-test", vehicle, stop=threading.Event(),
                                      clock=RealTimeClock(TIME_SCALE, origin_ns=origin))
    finally:
        stop.set()
        th.join(30)
    return out["vehicle"], out["controller"]


@pytest.mark.slow
def test_real_time_run_agrees_with_virtual_time():
    vehicle, controller = specs()
    virtual = simulate(vehicle, controller).summary
    real, ctl = run_threads()
    assert real["mode"] == "real-time"
    assert real["rms_yaw_error_deg_s"] == pytest.approx(virtual["rms_yaw_error_deg_s"], rel=0.35)
    assert real["max_abs_fyf_n"] == pytest.approx(virtual["max_abs_fyf_n"], rel=0.35)
    dv, dr = virtual["loop_delay_s"], real["loop_delay_s"]
    assert dr["count"] > 0.9 * dv["count"]
    assert dr["median_s"] == pytest.approx(dv["median_s"], abs=0.003)
    # frames reach the transport close to their emulated end of frame
    assert real["emit_lateness_s"]["median_s"] < 0.001
    assert real["frames"]["VDM_Sensors"] == pytest.approx(virtual["frames"]["VDM_Sensors"], abs=2)
    assert ctl["commands"].get("ACTIVE", 0) + ctl["commands"].get("SATURATED", 0) > 500
