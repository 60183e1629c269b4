"""The single-track plant reproduces textbook behaviour, integrates deterministically and converges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canhil.errors import InputError
from canhil.vehicle.manoeuvres import MANOEUVRES, yaw_rate_reference
from canhil.vehicle.openloop import run_steer
from canhil.vehicle.params import G, VehicleParams
from canhil.vehicle.plant import Plant, TrackingStats, actuator_step
from canhil.vehicle.tyre import make_tyre

MODELS = ("fiala", "pacejka")


def steady_state(params: VehicleParams, delta: float, duration: float = 8.0) -> Plant:
    plant = Plant(params)
    plant.set_steer_command(delta)
    plant.advance_to(duration)
    return plant


@pytest.mark.parametrize("model", MODELS)
def test_linear_range_yaw_gain_equals_the_reference(model: str) -> None:
    params = VehicleParams(mu=1.0, tyre_model=model)
    delta = math.radians(0.05)
    out = steady_state(params, delta).outputs()
    assert out.r == pytest.approx(yaw_rate_reference(delta, params.vx, params), rel=5e-3)
    assert out.ay == pytest.approx(params.vx * out.r, rel=1e-6)  # steady: v̇y = 0


@pytest.mark.parametrize("model", MODELS)
def test_large_request_on_low_mu_saturates_the_front_axle_first(model: str) -> None:
    """Quasi-static ramp steer to 6° (r_d ≈ 24 deg/s) on μ = 0.3: the understeering car ploughs."""
    params = VehicleParams(mu=0.3, tyre_model=model)
    trace = run_steer(params, lambda t: math.radians(min(0.1 * t, 6.0)), 65.0)
    front = np.abs(trace["fyf"]) / (params.mu * params.fzf)
    rear = np.abs(trace["fyr"]) / (params.mu * params.fzr)
    assert front.max() == pytest.approx(1.0, abs=1e-6)
    assert rear.max() <= 1.0 + 1e-12
    at_limit = np.argmax(front >= 0.999)
    assert np.all(rear[: at_limit + 1] < front[: at_limit + 1] + 1e-12)
    assert rear[at_limit] < 0.999
    assert trace["ay"][at_limit] == pytest.approx(params.mu * G, rel=0.01)
    # the yaw rate saturates near μg/vx, far below what the driver asks for
    r_end = trace["r"][-1]
    assert r_end == pytest.approx(params.mu * G / params.vx, rel=0.03)
    assert r_end < 0.3 * trace["r_d"][-1]
    assert abs(trace["alpha_f"][-1]) > make_tyre(model, params.cf, params.mu, params.fzf).peak_slip


@pytest.mark.parametrize("model", MODELS)
def test_weak_rear_axle_saturates_at_mu_fz_and_the_car_spins(model: str) -> None:
    params = VehicleParams(mu=0.3, tyre_model=model, cf=90000.0, cr0=30000.0)  # oversteering car
    trace = run_steer(params, lambda t: math.radians(1.0) if t < 1.0 else 0.0, 5.0, sample_dt=0.001)
    rear = np.abs(trace["fyr"])
    assert rear.max() == pytest.approx(params.mu * params.fzr, rel=1e-6)
    assert rear.max() <= params.mu * params.fzr * (1 + 1e-12)
    sideslip = math.atan2(abs(trace["vy"][-1]), trace["vx"][-1])
    assert sideslip > math.radians(20.0)  # steering was released at 1 s, yet the car keeps rotating


def test_actuator_rate_limit_and_lag_are_visible() -> None:
    params = VehicleParams()  # 1 rad/s, 20 ms lag
    plant = Plant(params)
    plant.set_steer_command(0.2)
    plant.advance_to(0.1)
    assert plant.outputs().delta == pytest.approx(0.1, rel=1e-12)  # rate limited ramp
    small = Plant(params)
    small.set_steer_command(0.005)  # inside the linear band rate·lag = 0.02 rad
    small.advance_to(params.steer_lag)
    assert small.outputs().delta == pytest.approx(0.005 * (1 - math.exp(-1)), rel=1e-12)


def test_road_wheel_angle_is_limited_but_the_demand_is_reported() -> None:
    params = VehicleParams(mu=1.0)
    plant = Plant(params)
    plant.set_steer_command(1.0)
    plant.advance_to(2.0)
    out = plant.outputs()
    assert out.delta == pytest.approx(params.steer_max, abs=1e-12)
    assert out.delta_cmd == plant.delta_cmd == 1.0


@pytest.mark.parametrize("lag", [0.0, 0.02, 0.2])
def test_exact_actuator_solution_matches_a_fine_euler_integration(lag: float) -> None:
    rate, target, delta, h = 1.0, 0.3, -0.05, 1e-6
    expected = delta
    for _ in range(round(0.5 / h)):
        error = target - expected
        if lag:
            expected += h * max(-rate, min(rate, error / lag))
        else:  # pure rate limit: move at full rate, stop on the target
            expected += math.copysign(min(rate * h, abs(error)), error)
    assert actuator_step(delta, target, 0.5, lag, rate) == pytest.approx(expected, abs=1e-5)


def run_on_grid(params: VehicleParams, instants: list[float]) -> np.ndarray:
    """Drive the plant through a lane change, updating the command at each of ``instants``."""
    manoeuvre = MANOEUVRES["slc"]
    plant = Plant(params)
    rows = []
    for t in instants:
        plant.advance_to(t)
        plant.set_steer_command(manoeuvre.steer(t))
        out = plant.outputs()
        rows.append((out.vy, out.r, out.ay, out.fyf, out.fyr, out.delta, out.y))
    return np.array(rows)


def test_same_inputs_give_identical_arrays() -> None:
    instants = [k * 0.0013 for k in range(3000)]
    a = run_on_grid(VehicleParams(), instants)
    b = run_on_grid(VehicleParams(), instants)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("model", MODELS)
def test_halving_the_step_changes_little(model: str) -> None:
    instants = [k * 0.01 for k in range(601)]
    runs = [run_on_grid(VehicleParams(dt=dt, tyre_model=model), instants) for dt in (0.002, 0.001, 0.0005)]
    change_coarse = np.abs(runs[0] - runs[1]).max(axis=0)
    change_fine = np.abs(runs[1] - runs[2]).max(axis=0)
    scale = np.abs(runs[2]).max(axis=0)
    assert np.all(change_fine < 1e-8 * scale)
    # Pacejka is smooth, so RK4 shows its fourth order (about 16x per halving). The brush model's z·|z| term
    # has a kink in its second derivative at zero slip, which costs some order at every zero crossing.
    if model == "pacejka":
        integrated = [0, 1, 2, 3, 4, 6]  # all but δ, which is solved exactly
        assert np.all(change_fine[integrated] < change_coarse[integrated] / 12)


def test_advance_to_lands_exactly_on_event_instants() -> None:
    plant = Plant(VehicleParams())
    plant.set_steer_command(0.01)
    for t in (0.0004, 0.0011, 0.0011, 0.5, 0.5000003):
        plant.advance_to(t)
        assert plant.t == t
        assert plant.outputs().t == t
    # irregular instants give (nearly) the same state as a regular grid
    regular = Plant(VehicleParams())
    regular.set_steer_command(0.01)
    regular.advance_to(0.5000003)
    assert plant.outputs().r == pytest.approx(regular.outputs().r, rel=1e-7)


def test_outputs_follow_every_change() -> None:
    plant = Plant(VehicleParams())
    plant.set_steer_command(0.02)
    plant.advance_to(0.5)
    before = plant.outputs()
    assert plant.outputs() == before
    plant.set_steer_command(-0.01)
    assert plant.outputs().delta_cmd == -0.01 and plant.outputs().delta == before.delta
    plant.set_vx(20.0)
    after_vx = plant.outputs()
    assert after_vx.vx == 20.0 and after_vx.alpha_f != before.alpha_f
    plant.advance_to(0.5004)
    assert plant.outputs().t == 0.5004 and plant.outputs().delta < before.delta


def test_slowly_varying_speed_follows_the_reference() -> None:
    params = VehicleParams(mu=1.0)
    delta = math.radians(0.05)
    trace = run_steer(params, lambda t: delta, 12.0, speed=lambda t: 30.0 - t)
    assert trace["vx"][-1] == pytest.approx(18.0)
    assert trace["r"][-1] == pytest.approx(yaw_rate_reference(delta, 18.0, params), rel=0.02)


@pytest.mark.parametrize("call", [
    lambda p: p.advance_to(-0.1),
    lambda p: p.advance_to(math.nan),
    lambda p: p.set_steer_command(math.inf),
    lambda p: p.set_vx(0.0),
    lambda p: p.set_vx(-30.0),
])
def test_bad_calls_raise_input_error(call) -> None:
    plant = Plant(VehicleParams())
    with pytest.raises(InputError):
        call(plant)


def test_going_back_in_time_is_refused_with_both_times() -> None:
    plant = Plant(VehicleParams())
    plant.advance_to(1.0)
    with pytest.raises(InputError, match="backwards.*1.0.*0.5"):
        plant.advance_to(0.5)


@pytest.mark.parametrize("model", MODELS)
def test_the_compiled_step_and_sample_is_advance_outputs_and_the_metrics_arithmetic(model: str) -> None:
    """advance_and_sample gives the plant advance_to gives, and adds what the 1 ms metrics computed in Python
    from outputs(), bit for bit (a steer reversal on μ = 0.3, so the tyres saturate and the peaks move)."""
    params = VehicleParams(mu=0.3, tyre_model=model)
    a, b = Plant(params), Plant(params)
    stats = TrackingStats()
    n, sq, peak = 0, 0.0, {"err": 0.0, "vy": 0.0, "ay": 0.0, "fyf": 0.0}
    for k in range(1, 3001):
        t = k * 0.001 + (0.0004 if k % 7 == 0 else 0.0)  # off the RK4 grid now and then, as bus events are
        request = math.radians(4.0 if t < 1.5 else -4.0)
        r_ref = yaw_rate_reference(request, params.vx, params)
        a.advance_and_sample(t, r_ref, stats)
        b.advance_to(t)
        out = b.outputs()
        err = (out.r - r_ref) * (180.0 / math.pi)
        n, sq = n + 1, sq + err * err
        for key, value in (("err", err), ("vy", out.vy), ("ay", out.ay), ("fyf", out.fyf)):
            peak[key] = max(peak[key], abs(value))
        assert a.outputs() == out
        a.set_steer_command(request)
        b.set_steer_command(request)
    assert (stats.n, stats.sq_err, stats.peak_err, stats.peak_vy, stats.peak_ay, stats.peak_fyf) == \
           (n, sq, peak["err"], peak["vy"], peak["ay"], peak["fyf"])
    assert peak["fyf"] == pytest.approx(params.mu * params.fzf, rel=0.05)  # the front axle saturated
    with pytest.raises(InputError, match="backwards"):
        a.advance_and_sample(1.0, 0.0, stats)


@pytest.mark.parametrize("model", MODELS)
def test_compiled_ticks_are_the_step_and_sample_of_each_tick(model: str) -> None:
    """run_ticks gives the plant and statistics that advance_and_sample at each tick gives against
    yaw_rate_reference of the manoeuvre's request, bit for bit, from a plant off the tick grid."""
    params = VehicleParams(mu=0.3, tyre_model=model)
    dlc = MANOEUVRES["dlc"]
    a, b = Plant(params), Plant(params)
    sa, sb = TrackingStats(), TrackingStats()
    for p in (a, b):
        p.set_steer_command(math.radians(1.0))
        p.advance_to(0.0004)
    den = params.l * (1.0 + params.kus * params.vx * params.vx)
    assert a.run_ticks(1_000_000, 6_000_000, 1_000_000, dlc.segment_rows, den, sa) == 7_000_000
    for k in range(1, 7):
        b.advance_and_sample(k / 1000, yaw_rate_reference(dlc.steer(k / 1000), params.vx, params), sb)
    assert a.outputs() == b.outputs()
    assert (sa.n, sa.sq_err, sa.peak_err, sa.peak_fyf) == (sb.n, sb.sq_err, sb.peak_err, sb.peak_fyf) and sa.n == 6
    assert a.run_ticks(7_000_000, 6_999_999, 1_000_000, dlc.segment_rows, den, sa) == 7_000_000  # none due
    with pytest.raises(ValueError, match="backwards"):
        a.run_ticks(1_000_000, 2_000_000, 1_000_000, dlc.segment_rows, den, sa)
