"""Manoeuvre shapes read from the paper's figures, the catalogue, and the yaw-rate reference eq. (50)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canhil.errors import InputError
from canhil.vehicle.manoeuvres import MANOEUVRES, Chirp, Manoeuvre, Sine, Step, get_manoeuvre, yaw_rate_reference
from canhil.vehicle.openloop import run_manoeuvre
from canhil.vehicle.params import VehicleParams

DEG = math.pi / 180


def test_single_lane_change_shape() -> None:
    slc = get_manoeuvre("slc")
    assert (slc.duration, slc.vx, slc.mu) == (6.0, 30.0, 0.3)
    assert slc.steer(1.75) == pytest.approx(1.5 * DEG)
    assert slc.steer(3.25) == pytest.approx(-1.5 * DEG)
    for t in (0.0, 0.99, 1.0, 2.5, 4.0, 4.01, 6.0):
        assert slc.steer(t) == pytest.approx(0.0, abs=1e-15)


def test_double_lane_change_shape() -> None:
    dlc = get_manoeuvre("dlc")
    assert (dlc.duration, dlc.vx, dlc.mu) == (10.0, 30.0, 0.3)
    assert dlc.steer(2.0) == pytest.approx(1.0 * DEG)
    assert dlc.steer(4.0) == pytest.approx(-1.0 * DEG)
    assert dlc.steer(6.0) == pytest.approx(-1.0 * DEG)
    assert dlc.steer(8.0) == pytest.approx(1.0 * DEG)
    t = np.linspace(0.0, 10.0, 10001)
    steer = np.array([dlc.steer(x) for x in t])
    assert np.all(steer[t > 9.0] == 0.0) and np.all(steer[t < 1.0] == 0.0)
    assert np.abs(np.diff(steer)).max() < 2 * math.pi / 4 * DEG * 1e-3 * 1.01  # continuous, no jump at 5 s


def test_step_and_sweep() -> None:
    step, sweep = get_manoeuvre("step"), get_manoeuvre("sweep")
    assert step.steer(0.999) == 0.0 and step.steer(1.0) == step.steer(4.0) == pytest.approx(0.5 * DEG)
    t = np.linspace(1.001, 10.999, 200001)
    steer = np.array([sweep.steer(x) for x in t])
    crossings = t[1:][np.diff(np.signbit(steer)) != 0]
    # phase 2π·(0.2·10 + 0.5·1.8·10) = 11 cycles, so 21 zero crossings strictly inside (1, 11)
    assert len(crossings) == 21
    assert np.diff(crossings[-3:]).mean() == pytest.approx(1 / (2 * 2.0), rel=0.05)  # half period at 2 Hz
    assert np.abs(steer).max() == pytest.approx(0.5 * DEG, rel=1e-4)
    assert sweep.steer(0.5) == sweep.steer(11.5) == 0.0


def test_catalogue_and_unknown_name() -> None:
    assert {"slc", "dlc", "step", "sweep"} <= set(MANOEUVRES)
    for name, manoeuvre in MANOEUVRES.items():
        assert manoeuvre.name == name and manoeuvre.title
    with pytest.raises(InputError, match=r"^unknown scenario 'x' \(known: dlc, slc, step, sweep\)$"):
        get_manoeuvre("x")


def test_speed_varies_linearly_and_must_stay_positive() -> None:
    braking = Manoeuvre("brake", "braking", 10.0, 30.0, 0.8, (Sine(1.0, 3.0, DEG),), accel=-2.0)
    assert braking.speed(5.0) == 20.0
    with pytest.raises(InputError, match="speed"):
        Manoeuvre("stop", "stop", 10.0, 30.0, 0.8, (), accel=-3.0)
    with pytest.raises(InputError, match="'mu'"):
        Manoeuvre("ice", "ice", 10.0, 30.0, 0.0, ())


def test_yaw_rate_reference_matches_eq_50() -> None:
    params = VehicleParams()
    r_d = yaw_rate_reference(1.5 * DEG, 30.0, params)
    assert r_d == pytest.approx(30.0 * 1.5 * DEG / (2.7 * (1 + 0.002 * 900)))
    assert math.degrees(r_d) == pytest.approx(5.95, abs=0.01)
    assert yaw_rate_reference(-1.5 * DEG, 30.0, params) == -r_d


def test_open_loop_lane_change_uses_the_scenario_road() -> None:
    trace = run_manoeuvre(get_manoeuvre("slc"), VehicleParams(mu=1.0, vx=20.0))
    assert trace["t"][-1] == pytest.approx(6.0)
    assert np.all(trace["vx"] == 30.0)
    # on μ = 0.3 the 1.5° request asks for more than the road gives: vx·r_d > μg
    assert 30.0 * trace["r_d"].max() > 0.3 * 9.81
    assert np.abs(trace["ay"]).max() < 0.3 * 9.81
    assert trace["delta_sw"][175] == pytest.approx(1.5 * DEG)


def _python_steer(segments, t: float) -> float:
    """The segments' formulas as the module's docstrings state them, in plain Python (the reference)."""
    total = 0.0
    for s in segments:
        if isinstance(s, Sine):
            tau = t - s.start
            total += 0.0 if tau < 0.0 or tau > s.periods * s.period else \
                s.amplitude * math.sin(2.0 * math.pi * tau / s.period)
        elif isinstance(s, Step):
            total += s.amplitude if t >= s.start else 0.0
        else:
            tau, span = t - s.start, s.end - s.start
            total += 0.0 if tau < 0.0 or tau > span else \
                s.amplitude * math.sin(2.0 * math.pi * (s.f0 * tau + 0.5 * (s.f1 - s.f0) * tau * tau / span))
    return total


def test_the_compiled_steering_request_is_the_segments_formulas_bit_for_bit() -> None:
    mixed = Manoeuvre("mixed", "all kinds", 12.0, 30.0, 0.3,
                      (Sine(1, 3, 2 * DEG, 1.5), Step(2.5, -0.3 * DEG), Chirp(1.0, 11.0, 0.5 * DEG, 0.2, 2.0)))
    times = [k * 0.001 for k in range(12_001)] + [1.0, 2.5, 5.5, 11.0, 11.0000001, -1.0]
    for m in (*MANOEUVRES.values(), mixed):
        got = [m.steer(t) for t in times]
        assert got == [_python_steer(m.segments, t) for t in times], m.name
        assert any(got)


def test_a_segment_that_is_not_numbers_is_refused() -> None:
    bad = Manoeuvre("bad", "bad", 5.0, 30.0, 0.3, (Sine(1.0, "3", 1.0),))
    with pytest.raises(TypeError):
        bad.steer(2.0)
