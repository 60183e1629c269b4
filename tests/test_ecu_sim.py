"""The whole loop in virtual time: it closes, Fyf stays within ±u_max, the delay comes from bus timing, runs are
reproducible to the bit, E2E faults are counted, and both sides fall back and recover."""

from __future__ import annotations

import random
from functools import cache

import numpy as np
import pytest

from canhil.bus.frame import Frame, unstuffed_bits, worst_bits
from canhil.bus.presets import get_preset
from canhil.bus.session import BusSession
from canhil.bus.units import BitTiming
from canhil.clock import Clock, VirtualClock
from canhil.codec.messages import Contract
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.faults import FaultPlan
from canhil.ecu.metrics import RunMetrics
from canhil.ecu.runner import ControllerSpec, SimResult, VehicleSpec, simulate
from canhil.ecu.vehicle_ecu import VehicleEcu
from canhil.secure.attacks import AttackSpec
from canhil.trace.reader import LogReader
from canhil.vehicle.manoeuvres import get_manoeuvre

OFFSET_S = 0.001
UNSTUFFED = unstuffed_bits(Frame(0x1A1, bytes(8)))  # an 8-byte 11-bit frame: never shorter than this
WORST = worst_bits(Frame(0x1A1, bytes(8)))


def run(law: str = "hinf", bus: str = "ideal", scenario: str = "slc", *, trace=None, vehicle_faults=(),
        controller_faults=(), preset=None, duration=None) -> SimResult:
    vehicle = VehicleSpec(scenario=get_manoeuvre(scenario), preset=preset or get_preset(bus), record=True,
                          trace=trace, faults=FaultPlan.parse(vehicle_faults), duration_s=duration)
    controller = ControllerSpec(controller=load_controller(default_controller_path(law)), offset_s=OFFSET_S,
                                faults=FaultPlan.parse(controller_faults))
    return simulate(vehicle, controller)


@cache
def cached(law: str, bus: str, scenario: str = "slc") -> SimResult:
    return run(law, bus, scenario)


def series(result: SimResult, key: str) -> np.ndarray:
    return np.asarray(result.series[key])


# Controller 1 as printed (hinf) tracks loosely (z = ξ weighs vy far above the yaw-rate error).
@pytest.mark.parametrize("law, error_ratio", [("hinf", 0.8), ("lqr", 0.3), ("hinf-tracking", 0.2)])
def test_the_loop_closes_and_the_yaw_rate_follows_the_reference(law, error_ratio):
    res = cached(law, "loaded")
    r, r_ref = series(res, "r"), series(res, "r_ref")
    assert np.corrcoef(r, r_ref)[0, 1] > 0.8
    assert np.sqrt(np.mean((r - r_ref) ** 2)) < error_ratio * np.sqrt(np.mean(r_ref**2))
    assert series(res, "controlled")[200:].min() == 1.0  # the controller steered the whole run
    assert res.summary["commands_applied"] > 500


@pytest.mark.parametrize("law", ["lqr-paper", "lqr"])
def test_fyf_demand_never_exceeds_u_max_even_when_the_law_saturates(law, tmp_path):
    res = run(law, "loaded", trace=tmp_path / "run.log")
    u_max = res.summary["u_max_n"]
    assert res.summary["saturated_fraction"] > 0.05
    assert res.summary["max_abs_fyf_demand_n"] <= u_max + 0.05
    contract = Contract.load()
    demands = [contract.command.decode(f.data)["FyfDemand"]
               for f in LogReader(tmp_path / "run.log") if f.can_id == contract.command.frame_id]
    assert len(demands) > 500
    assert max(abs(d) for d in demands) <= u_max + 0.05  # 0.1 N resolution on the wire
    assert max(abs(d) for d in demands) >= u_max - 0.05


def test_loop_delay_on_loaded_is_much_larger_than_on_ideal():
    ideal = cached("hinf", "ideal").summary["loop_delay_s"]
    loaded = cached("hinf", "loaded").summary["loop_delay_s"]
    assert loaded["median_s"] > 5 * ideal["median_s"]
    assert loaded["max_s"] > 0.012  # towards the paper's 20 ms


def test_on_the_ideal_bus_the_delay_is_the_task_phase_plus_the_command_frame():
    """No injected constant: sampling at t, the task at t + offset, then the command frame's own bits."""
    d = cached("hinf", "ideal").summary["loop_delay_s"]
    bitrate = get_preset("ideal").bitrate
    assert d["min_s"] >= OFFSET_S + UNSTUFFED / bitrate
    assert d["max_s"] <= OFFSET_S + WORST / bitrate + 1e-9


def test_on_a_slow_bus_without_restbus_the_command_also_waits_for_the_frame_on_the_wire():
    """At 125 kbit/s VDM_Chassis (lower priority, but on the wire when the command is queued) blocks it."""
    slow = get_preset("ideal").replace(name="slow", bitrate=125_000)
    d = run(preset=slow, duration=1.0).summary["loop_delay_s"]
    assert d["min_s"] >= OFFSET_S + UNSTUFFED / 125_000
    assert d["max_s"] <= OFFSET_S + 2 * WORST / 125_000 + 1e-9  # blocking by one frame, then its own
    assert d["median_s"] > OFFSET_S + 1.5 * UNSTUFFED / 125_000


def test_same_seed_same_trace_bit_for_bit_other_seed_differs(tmp_path):
    preset = get_preset("loaded").replace(phasing="random", seed=7)
    other = preset.replace(seed=8)
    run(preset=preset, trace=tmp_path / "a.log", duration=1.0)
    run(preset=preset, trace=tmp_path / "b.log", duration=1.0)
    run(preset=other, trace=tmp_path / "c.log", duration=1.0)
    a, b, c = ((tmp_path / f"{n}.log").read_bytes() for n in "abc")
    assert len(a) > 10_000 and a == b and a != c


@pytest.mark.parametrize("kind, status", [("crc", "WRONG_CRC"), ("length", "WRONG_LENGTH"),
                                          ("repeat", "REPEATED"), ("skip", "WRONG_SEQUENCE")])
def test_one_faulty_sensor_frame_is_counted_and_bridged(kind, status):
    res = run(vehicle_faults=[f"VDM_Sensors:{kind}:2.0-2.005"], duration=3.0)  # exactly one frame
    seen = res.summary["e2e_errors"]["received_by_controller"].get("VDM_Sensors", {})
    assert seen.get(status, 0) == 1
    assert res.summary["fallback_events"]["controller"] == 0  # the last valid data bridge one frame


def test_a_burst_of_faulty_sensor_frames_makes_the_controller_fall_back_until_data_are_good_again():
    res = run(vehicle_faults=["VDM_Sensors:crc:2.0-2.2"], duration=3.0)
    assert res.summary["e2e_errors"]["received_by_controller"]["VDM_Sensors"]["WRONG_CRC"] == 20
    assert res.summary["fallback_events"]["controller"] == 1
    assert series(res, "controlled")[series(res, "t") > 2.4].min() == 1.0


def test_faulty_command_frames_are_caught_by_the_vehicle():
    res = run(controller_faults=["LCC_Command:crc:2.0-2.05"], duration=3.0)
    assert res.summary["e2e_errors"]["received_by_vehicle"]["LCC_Command"]["WRONG_CRC"] == 5


def test_controller_falls_back_when_sensor_frames_stop_and_recovers():
    res = run(vehicle_faults=["VDM_Sensors:drop:2.0-2.5"], duration=4.0)
    assert res.summary["fallback_events"]["controller"] == 1
    t, controlled = series(res, "t"), series(res, "controlled")
    assert controlled[(t > 2.1) & (t < 2.5)].max() == 0.0  # the car was steered by its driver meanwhile
    assert controlled[t > 2.7].min() == 1.0
    steer, request = series(res, "steer_cmd"), series(res, "steer_request")
    during = (t > 2.1) & (t < 2.5)
    np.testing.assert_allclose(steer[during], request[during], atol=1e-12)


def test_vehicle_falls_back_when_commands_stop_and_recovers():
    res = run(controller_faults=["LCC_Command:drop:3.0-3.4"], duration=5.0)
    assert res.summary["fallback_events"]["vehicle"] == 1
    t, controlled = series(res, "t"), series(res, "controlled")
    timeout = 0.05
    assert controlled[(t > 3.0 + timeout + 0.005) & (t < 3.4)].max() == 0.0
    assert controlled[(t > 3.0) & (t < 3.0 + timeout - 0.015)].min() == 1.0  # not before the timeout
    assert controlled[t > 3.5].min() == 1.0


def test_bit_errors_on_the_bus_cost_error_frames_and_retransmissions_that_lengthen_the_delay(tmp_path):
    clean = get_preset("loaded").replace(name="clean")
    noisy = clean.replace(name="noisy", bit_error_rate=2e-4)
    quiet, hit = run(preset=clean, duration=2.0), run(preset=noisy, duration=2.0, trace=tmp_path / "noisy.log")
    assert quiet.summary["error_frames"] == 0 and hit.summary["error_frames"] > 20
    assert hit.summary["response_s"]["VDM_Sensors"]["max_s"] > quiet.summary["response_s"]["VDM_Sensors"]["max_s"]
    errors_logged = sum(1 for f in LogReader(tmp_path / "noisy.log") if f.error)
    assert errors_logged == hit.summary["error_frames"]


def test_event_triggered_controller_skips_the_task_wait_and_stays_within_its_budget():
    vehicle = VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("loaded"), duration_s=2.0)
    periodic = ControllerSpec(controller=load_controller(default_controller_path("hinf")))
    triggered = periodic.replace(event_triggered=True)
    p, e = simulate(vehicle, periodic), simulate(vehicle, triggered)
    dp, de = p.summary["loop_delay_s"], e.summary["loop_delay_s"]
    assert de["median_s"] < dp["median_s"] - 0.005  # no waiting for the next 10 ms task
    assert de["max_s"] <= e.budget.total_s < p.budget.total_s
    assert de["count"] > 150


def test_run_metrics_count_applied_commands_above_the_controller_limit():

    m = RunMetrics(u_max=1000.0, resolution=0.1)
    for demand in (999.0, -1000.04, 1000.06, -1200.0):  # within half a quantum of the limit is the limit
        m.command(demand, saturated=abs(demand) >= 1000)
    bus = BusSession(BitTiming(500_000)).summary(0)
    s = m.summary(bus)
    assert s["commands_over_limit"] == 2 and s["u_max_n"] == 1000.0
    assert RunMetrics(u_max=None, resolution=0.1).summary(bus)["commands_over_limit"] is None


def test_the_clock_peeks_at_and_steps_through_its_events():
    clock, seen = VirtualClock(), []
    clock.call_at(30, lambda: seen.append(("b", clock.now())))
    early = clock.call_at(10, lambda: seen.append(("x", clock.now())))
    clock.every(20, lambda: seen.append(("p", clock.now())), offset=20, priority=1)
    early.cancel()
    assert clock.peek() == 20  # the cancelled event is not next
    assert clock.step() and seen == [("p", 20)] and clock.peek() == 30
    clock.step()
    clock.step()
    assert seen == [("p", 20), ("b", 30), ("p", 40)] and clock.peek() == 60
    assert not VirtualClock().step()


class _SteppedClock(VirtualClock):
    """The virtual clock on the generic loop of ``Clock`` (peek, pass the time, step): the reference its own
    written-out loop must follow event for event."""

    _run = Clock._run


@pytest.mark.parametrize("seed", range(30))
def test_the_virtual_clock_runs_events_and_pollers_as_the_generic_loop_does(seed):
    def trace(clock_type: type[VirtualClock]) -> list:
        rng = random.Random(seed)
        clock, seen = clock_type(), []
        inbox: list[int] = []

        def poll(timeout: float) -> bool:  # input "arrives" when an event sends it, as a transport's does
            seen.append(("poll", clock.now(), len(inbox)))
            had = bool(inbox)
            while inbox:
                n = inbox.pop()
                if n % 2 == 0:  # handling input schedules something, possibly now
                    clock.call_at(clock.now() + rng.randrange(3), lambda n=n: seen.append(("reply", n)))
            return had

        clock.add_poller(poll)

        def event(n: int) -> None:
            seen.append(("ev", n, clock.now()))
            if rng.random() < 0.6:
                inbox.append(n)
                clock.notify_io()
            if rng.random() < 0.2 and handles:
                rng.choice(handles).cancel()
            if n == 37:
                clock.stop()

        handles = [clock.call_at(rng.choice((rng.randrange(200), 149, 150)), lambda n=n: event(n),
                                 priority=rng.randrange(3)) for n in range(60)]
        handles.append(clock.every(7 + rng.randrange(20), lambda: event(-1), offset=rng.randrange(10)))
        clock.run(until=150)  # stopped early by event 37 if it runs before 150
        seen.append(("now", clock.now()))
        clock.run(until=400)
        seen.append(("now", clock.now()))
        return seen

    assert trace(VirtualClock) == trace(_SteppedClock)


@pytest.mark.parametrize("preset", [
    get_preset("loaded"),
    get_preset("loaded").replace(phasing="random", seed=5, jitter_us=80.0, bit_error_rate=2e-5),
    get_preset("loaded").replace(load_scale=1.6, payload="worst"),  # overloaded: frames wait long
], ids=["loaded", "jitter-and-bit-errors", "overloaded"])
def test_a_bus_that_lags_behind_the_clock_between_own_frames_gives_the_same_run(preset, tmp_path, monkeypatch):
    lagged = run(preset=preset, scenario="dlc", trace=tmp_path / "lagged.log", duration=3.0)
    monkeypatch.setattr(VehicleEcu, "_lagging_bus_allowed", lambda self: False)
    stepped = run(preset=preset, scenario="dlc", trace=tmp_path / "stepped.log", duration=3.0)
    assert lagged.summary == stepped.summary and lagged.series == stepped.series
    assert (tmp_path / "lagged.log").read_bytes() == (tmp_path / "stepped.log").read_bytes()
    assert (tmp_path / "lagged.log").read_bytes().count(b"\n") > 2000  # 3 s of the loaded bus


def test_the_bus_lags_only_in_virtual_time_without_observers_or_restbus_frames_to_hand_over(monkeypatch):
    seen = []
    start = VehicleEcu.start
    monkeypatch.setattr(VehicleEcu, "start", lambda self: (start(self), seen.append(self._bus_may_lag))[0])
    vehicle = VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("loaded"), duration_s=0.1)
    controller = ControllerSpec(controller=load_controller(default_controller_path("hinf")))
    simulate(vehicle, controller)
    simulate(vehicle, controller, python_can=True)  # python-can's channel carries every restbus frame
    simulate(vehicle.replace(attacks=(AttackSpec.parse("replay:0.02-0.05"),)), controller)
    assert seen == [True, False, False]
