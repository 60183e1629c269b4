"""The inner force loop: eq. (49) arithmetic, its limits, and the tyre-inversion alternative."""

from __future__ import annotations

import math

import pytest

from canhil.control.inner import PiForceLoop, default_inner, make_inner_loop, validate_inner
from canhil.errors import InputError
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.tyre import make_tyre

PARAMS = VehicleParams()


def test_eq49_is_pi_on_the_force_error():
    loop = make_inner_loop({"kind": "pi", "p1": 1e-5, "p2": 1e-3}, cf_front=PARAMS.cf, lf=PARAMS.lf)
    first = loop.update(500.0, 300.0, r=0.0, vy=None, vx=30.0, dt=0.01)
    assert first == pytest.approx(1e-5 * 200 + 1e-3 * 200 * 0.01)
    second = loop.update(500.0, 400.0, r=0.0, vy=None, vx=30.0, dt=0.01)
    assert second == pytest.approx(1e-5 * 100 + 1e-3 * (2.0 + 1.0))
    loop.reset()
    assert loop.update(0.0, 0.0, r=0.0, vy=None, vx=30.0, dt=0.01) == 0.0


def test_feed_forward_adds_the_linear_tyre_inverse():
    settings = {"kind": "pi", "p1": 1e-5, "p2": 1e-3, "feedforward": True}
    loop = make_inner_loop(settings, cf_front=40000.0, lf=PARAMS.lf)
    assert loop.update(800.0, 800.0, r=0.1, vy=None, vx=30.0, dt=0.01) == pytest.approx(800.0 / 40000.0)


def test_without_a_measurement_the_integral_is_held():
    loop = PiForceLoop(1e-5, 1e-3, cf_front=PARAMS.cf)
    for _ in range(5):
        assert loop.update(1000.0, None, r=0.0, vy=None, vx=30.0, dt=0.01) == 0.0
    assert loop.integral == 0.0


def test_output_limit_stops_the_integral():
    loop = PiForceLoop(1e-5, 1e-3, cf_front=PARAMS.cf, delta_max=0.05)
    for _ in range(100):  # the force never comes (e.g. the tyre is saturated); each period adds 0.01 rad
        delta = loop.update(1000.0, 0.0, r=0.0, vy=None, vx=30.0, dt=0.01)
    assert delta == 0.05
    assert 1e-3 * loop.integral == pytest.approx(0.04)  # stopped at the limit, not wound for 100 periods
    assert loop.update(0.0, 500.0, r=0.0, vy=None, vx=30.0, dt=0.01) < 0.05  # leaves the limit at once


def test_default_gains_scale_with_the_front_stiffness():
    settings = default_inner(PARAMS.cf)
    assert settings["kind"] == "pi" and settings["feedforward"] is False
    assert settings["p1"] * PARAMS.cf == pytest.approx(0.1) and settings["p2"] * PARAMS.cf == pytest.approx(12.0)
    assert validate_inner(settings) == settings


def test_tyre_inversion_reproduces_the_demanded_force_on_the_plant_tyre():
    tyre = make_tyre(PARAMS.tyre_model, PARAMS.cf, PARAMS.mu, PARAMS.fzf)
    loop = make_inner_loop({"kind": "inversion"}, cf_front=PARAMS.cf, lf=PARAMS.lf, slip_for_force=tyre.slip)
    vy, r, vx = -0.2, 0.08, 30.0
    delta = loop.update(900.0, None, r=r, vy=vy, vx=vx, dt=0.01)
    alpha_f = delta - math.atan((vy + PARAMS.lf * r) / vx)
    assert tyre.force(alpha_f) == pytest.approx(900.0, rel=1e-9)
    with pytest.raises(InputError, match="needs the lateral velocity vy"):
        loop.update(900.0, None, r=r, vy=None, vx=vx, dt=0.01)


def test_tyre_inversion_needs_a_tyre_inverse():
    with pytest.raises(InputError, match="slip_for_force"):
        make_inner_loop({"kind": "inversion"}, cf_front=PARAMS.cf, lf=PARAMS.lf)


@pytest.mark.parametrize(("settings", "message"), [
    ({"kind": "pid"}, "'kind' must be one of"), ([], "must be an object"),
    ({"kind": "pi", "p1": -1.0, "p2": 1e-4}, "'p1'"), ({"kind": "pi", "p1": 1e-6}, "'p2'"),
    ({"kind": "pi", "p1": 1e-6, "p2": 1e-4, "feedforward": 1}, "'feedforward'"),
    ({"kind": "pi", "p1": 1e-6, "p2": 1e-4, "period_s": 0}, "'period_s'"),
])
def test_bad_settings_name_the_key(settings, message):
    with pytest.raises(InputError, match=message):
        validate_inner(settings)


def test_bad_runtime_values_are_refused():
    loop = make_inner_loop(default_inner(PARAMS.cf), cf_front=PARAMS.cf, lf=PARAMS.lf)
    with pytest.raises(InputError, match="vx"):
        loop.update(0.0, 0.0, r=0.0, vy=None, vx=0.0, dt=0.01)
    with pytest.raises(InputError, match="dt"):
        loop.update(0.0, 0.0, r=0.0, vy=None, vx=30.0, dt=-0.01)
    with pytest.raises(InputError, match="cf_front"):
        make_inner_loop(default_inner(PARAMS.cf), cf_front=0.0, lf=PARAMS.lf)
