"""The analytical loop-delay budget: hand-checked terms, the messages it counts, and the bound held by runs."""

from __future__ import annotations

import math

import pytest

from canhil.bus.presets import get_preset
from canhil.codec.dbc import load_database
from canhil.codec.messages import Contract
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.budget import loop_delay_budget
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.vehicle.manoeuvres import get_manoeuvre

US = 1e-6


@pytest.fixture(scope="module")
def dbc() -> tuple[object, Contract]:
    db = load_database()
    return db, Contract.from_database(db)


def budget(dbc, preset, *, ts=None, tc=None, event=False):
    db, contract = dbc
    return loop_delay_budget(db, contract, preset, sensor_period_s=ts, controller_period_s=tc,
                             event_triggered=event)


def test_ideal_bus_terms_by_hand(dbc) -> None:
    # 1 Mbit/s, three 8-byte frames of 135 worst-case bits: the sensor frame (highest) waits for one lower
    # frame already on the wire; the command also for the sensor frame.
    b = budget(dbc, get_preset("ideal"))
    assert b.sensor_wcrt_s == pytest.approx(270 * US)
    assert b.command_wcrt_s == pytest.approx(405 * US)
    assert b.task_wait_s == pytest.approx(0.010)
    assert b.granularity_s == pytest.approx(2 * US)
    assert b.total_s == pytest.approx((270 + 10_000 + 405 + 2) * US)
    assert b.messages == 3 and b.schedulable and not b.exceeds(0.02)
    assert b.warning(0.02) is None
    assert "10.677 ms" in b.describe()


def test_event_triggered_has_no_task_term_and_the_sensor_response_as_jitter(dbc) -> None:
    b = budget(dbc, get_preset("ideal"), event=True)
    assert b.task_wait_s == 0
    # jitter 270 + blocking 135 + sensor interference 135 + own 135
    assert b.command_wcrt_s == pytest.approx(675 * US)
    assert b.total_s == pytest.approx(677 * US)


def test_task_term_is_the_sensor_period_whatever_the_controller_period(dbc) -> None:
    preset = get_preset("ideal")
    assert budget(dbc, preset, ts=0.02, tc=0.005).task_wait_s == pytest.approx(0.02)
    assert budget(dbc, preset, ts=0.005, tc=0.02).task_wait_s == pytest.approx(0.005)


def test_restbus_counted_only_when_the_preset_plays_it(dbc) -> None:
    loaded = get_preset("loaded")
    quiet = loaded.replace(restbus=False)
    db, _ = dbc
    periodic = [m for m in db.messages if m.cycle_time]
    esc = [m for m in periodic if "ESC" in m.senders]
    assert budget(dbc, loaded).messages == len(periodic)
    assert budget(dbc, quiet).messages == 3
    assert budget(dbc, loaded.replace(restbus_nodes=("ESC",))).messages == 3 + len(esc)
    assert budget(dbc, quiet).total_s < budget(dbc, loaded).total_s


def test_overloaded_bus_is_unbounded_and_warned_about(dbc) -> None:
    b = budget(dbc, get_preset("loaded").replace(bitrate=20_000))
    assert not b.bounded and math.isinf(b.total_s) and b.utilization > 1
    assert "unbounded" in b.describe()
    assert "unbounded" in b.warning(0.02)
    assert b.to_dict()["total_s"] is None


def test_bit_errors_void_the_bound(dbc) -> None:
    b = budget(dbc, get_preset("ideal").replace(bit_error_rate=1e-4))
    assert not b.assumes_no_errors
    assert "not a bound" in b.describe() and b.warning(1.0) is not None


def test_warning_when_the_bus_can_exceed_the_design_delay(dbc) -> None:
    b = budget(dbc, get_preset("loaded"))
    assert b.exceeds(b.total_s / 2) and not b.exceeds(b.total_s)
    assert "more than the controller's design tau_max" in b.warning(b.total_s / 2)
    assert b.warning(b.total_s) is None


LOADED_CASES = {
    "loaded preset": ({}, None, None, False, 0.004),
    "critical instant, worst payloads": ({"phasing": "synchronous", "payload": "worst"}, None, None, False, 0.0),
    "sensor 20 ms, controller 5 ms": ({"phasing": "synchronous", "payload": "worst"}, 0.02, 0.005, False, 0.001),
    "event-triggered": ({"phasing": "synchronous", "payload": "worst"}, None, None, True, 0.0),
}


@pytest.mark.parametrize("case", list(LOADED_CASES))
def test_observed_loop_delay_never_exceeds_the_budget(dbc, case: str) -> None:
    changes, ts, tc, event, offset = LOADED_CASES[case]
    preset = get_preset("loaded").replace(**changes)
    b = budget(dbc, preset, ts=ts, tc=tc, event=event)
    result = simulate(VehicleSpec(scenario=get_manoeuvre("slc"), preset=preset, duration_s=2.0, sensor_period_s=ts),
                      ControllerSpec(controller=load_controller(default_controller_path("hinf")), period_s=tc,
                                     event_triggered=event, offset_s=offset))
    observed = result.summary["loop_delay_s"]
    assert observed["count"] > 50
    assert observed["max_s"] <= b.total_s + 1e-9  # the clock rounds an end of frame up to the next ns
    if case == "sensor 20 ms, controller 5 ms":
        # re-used samples age past R_s + Tc + R_c: the task term has to be the sensor period
        assert observed["max_s"] > b.sensor_wcrt_s + b.controller_period_s + b.command_wcrt_s
