"""canhil.hil.run: a controller written against the public API only, in the loop of canhil sim.

The independent reference for "the user's controller runs exactly as a packaged one": the packaged laws
re-implemented here from their controller files' gains (a plain PI with conditional integration, as
``control/law.py`` documents it) must give ``canhil sim --law``'s own figures. The oscillation and delay checks are
held against the runs the paper reports on (the paper-tuned LQR rings on ``loaded``, not on ``ideal``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import canhil
import canhil.hil as hil
from canhil.cli import main

CONTROLLERS = Path(canhil.__file__).parent / "controllers"


class PackagedLawInPython:
    """Fyf = K·[vy, r − r_d, ∫(r − r_d)], the integral held while saturated and winding further (the packaged
    files' "clamp" anti-windup), written with nothing of canhil's but canhil.hil.yaw_rate_reference."""

    period_s = 0.01

    def __init__(self, law: str) -> None:
        data = json.loads((CONTROLLERS / f"{law}.json").read_text())
        self.k_vy, self.k_r, self.k_int = data["K"]
        self.u_max = data["u_max"]
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, t_s: float, inputs: dict[str, float]) -> dict[str, float]:
        error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
        base = self.k_vy * inputs["LatVelocity"] + self.k_r * error
        held = base + self.k_int * self.integral
        if abs(held) < self.u_max or self.k_int * error * held < 0:
            self.integral += error * self.period_s
        return {"FyfDemand": base + self.k_int * self.integral}


def sim_json(*argv: str, capsys: pytest.CaptureFixture[str]) -> dict:
    assert main(["sim", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


FIGURES = ("rms_yaw_error_deg_s", "peak_yaw_error_deg_s", "max_abs_vy_m_s", "max_abs_ay_m_s2", "max_abs_fyf_n",
           "max_abs_fyf_demand_n", "saturated_fraction")


@pytest.mark.parametrize("scenario", ["slc", "dlc"])
@pytest.mark.parametrize("bus", ["ideal", "loaded"])
def test_hinf_tracking_written_against_the_api_gives_canhil_sims_figures(scenario, bus, capsys):
    packaged = sim_json("--law", "hinf-tracking", "--scenario", scenario, "--bus", bus, capsys=capsys)
    mine = hil.run(PackagedLawInPython("hinf-tracking"), scenario=scenario, bus=bus).metrics
    for key in FIGURES:
        assert mine[key] == pytest.approx(packaged[key], rel=1e-9, abs=1e-9), key
    assert mine["commands_applied"] == packaged["commands_applied"]
    for key in ("count", "min_s", "median_s", "max_s"):
        assert mine["loop_delay_s"][key] == pytest.approx(packaged["loop_delay_s"][key], rel=1e-9), key
    assert mine["frames"] == packaged["frames"]


def test_two_runs_with_the_same_arguments_are_identical_and_the_seed_draws_the_bus():
    runs = [hil.run(PackagedLawInPython("hinf-tracking"), bus="loaded", seed=seed) for seed in (7, 7, 8)]
    assert runs[0].metrics == runs[1].metrics
    assert all(np.array_equal(runs[0].series[k], runs[1].series[k]) for k in runs[0].series)
    # the loaded preset's restbus payloads are random: another seed, other stuffing, other delays
    assert runs[2].metrics["loop_delay_s"] != runs[0].metrics["loop_delay_s"]
    assert runs[0].metrics["bus"]["seed"] == 7


def test_a_result_holds_metrics_series_trace_floor_and_verdict(tmp_path):
    trace = tmp_path / "wire.log"
    r = hil.run(PackagedLawInPython("hinf-tracking"), scenario="slc", bus="ideal", trace=trace, duration_s=5.0)
    assert r.trace == trace and trace.read_text().count("1A1#") == r.metrics["frames"]["LCC_Command"]
    n = 5001  # the 1 ms grid of 5 s, both ends
    assert set(r.series) >= {"t", "fyf", "fyf_demand", "r", "r_ref", "steer_request", "controlled"}
    assert all(len(v) == n for v in r.series.values()) and r.series["t"][-1] == pytest.approx(5.0)
    assert 0 < r.floor.rms_yaw_error_deg_s < r.metrics["rms_yaw_error_deg_s"]
    assert r.floor.u_max_n == r.u_max == 1125.0 and r.u_max_source == "controller"
    assert [c.name for c in r.verdict] == ["loop_closed", "limits_respected", "no_fallback", "no_faults",
                                           "no_oscillation", "tracking", "loop_delay_bound"]
    assert r.passed and r.faults == {}
    assert r.verdict["tracking"].status == "skipped"  # no factor given
    assert r.metrics["controller"]["dut"]["steps"] == r.metrics["controller"]["commands"]["ACTIVE"] + \
        r.metrics["controller"]["commands"].get("SATURATED", 0)


def test_the_paper_tuned_lqr_rings_on_the_loaded_bus_and_the_verdict_says_so():
    loaded = hil.run(PackagedLawInPython("lqr-paper"), bus="loaded")
    ideal = hil.run(PackagedLawInPython("lqr-paper"), bus="ideal")
    assert loaded.verdict["no_oscillation"].failed and not loaded.passed
    assert loaded.verdict["no_oscillation"].value > 0.05 * 1125
    assert ideal.verdict["no_oscillation"].passed
    for r in (loaded, ideal):
        bound = r.verdict["loop_delay_bound"]
        assert bound.passed and bound.value == r.metrics["loop_delay_s"]["max_s"] <= bound.limit


def test_tracking_is_judged_against_the_floor_with_the_factor_given():
    controller = PackagedLawInPython("hinf-tracking")
    tight, loose = (hil.run(controller, bus="ideal", tracking_factor=f).verdict["tracking"] for f in (1.0, 3.0))
    assert tight.failed and loose.passed  # nothing beats the full-preview floor; 1.3x of it is what this law does
    assert tight.value == loose.value == pytest.approx(1.31, abs=0.02)


class Feedforward:
    """Steers with the driver's own request: SteerAngleCmd bypasses the inner force loop."""

    period_s = 0.01
    angle = None

    def step(self, t_s, inputs):
        angle = inputs["SteerWheelReq"] if self.angle is None else self.angle
        return {"FyfDemand": 0.0, "SteerAngleCmd": angle}


def test_a_controller_that_returns_steer_angle_cmd_steers_directly():
    r = hil.run(Feedforward(), bus="ideal")
    s = r.series
    on = s["controlled"] == 1
    # held between commands, the steering command is the driver's request of at most one period plus the loop
    # delay (12 ms on ideal) before, as SteerWheelReq carries it (0.1 mrad resolution)
    lag = 12
    drift = np.max(np.abs(s["steer_request"][lag:] - s["steer_request"][:-lag]))
    assert np.max(np.abs(s["steer_cmd"][on] - s["steer_request"][on])) <= drift + 0.5e-4 + 0.5e-5
    assert np.max(np.abs(s["steer_cmd"])) == pytest.approx(np.max(np.abs(s["steer_request"])), abs=1e-4)
    assert r.metrics["max_abs_fyf_demand_n"] == 0.0 and r.metrics["controller"]["commands"].get("SATURATED", 0) == 0


def test_a_steering_angle_beyond_the_actuator_is_clamped_and_said_saturated():
    ff = Feedforward()
    ff.angle = 1.0  # rad: beyond the 0.35 rad of the actuator, and beyond what SteerAngleCmd carries
    r = hil.run(ff, bus="ideal", duration_s=0.5)
    assert r.metrics["saturated_fraction"] == 1.0
    on = r.series["controlled"] == 1
    assert np.allclose(r.series["steer_cmd"][on], 0.35, atol=1e-5)


class Greedy:
    """Asks for far more force than any tyre gives."""

    period_s = 0.01

    def __init__(self, u_max=None):
        if u_max is not None:
            self.u_max = u_max

    def step(self, t_s, inputs):
        return {"FyfDemand": 5000.0 * math.copysign(1.0, math.sin(7 * t_s))}


@pytest.mark.parametrize("u_max, source", [(None, "vehicle"), (800.0, "controller")])
def test_a_demand_beyond_u_max_is_clamped_counted_and_its_limit_reported(u_max, source):
    r = hil.run(Greedy(u_max), bus="ideal", duration_s=1.0)
    limit = 1125.0 if u_max is None else u_max
    assert (r.u_max, r.u_max_source) == (limit, source)
    assert r.metrics["u_max_n"] == limit and r.metrics["max_abs_fyf_demand_n"] == pytest.approx(limit, abs=0.1)
    assert r.metrics["saturated_fraction"] == 1.0 and r.metrics["commands_over_limit"] == 0
    assert r.verdict["limits_respected"].passed
    assert np.max(np.abs(r.series["fyf_demand"])) == pytest.approx(limit, abs=0.1)


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(hil_errors().InputError, match="unknown scenario 'nope'"):
        hil.run(Greedy(), scenario="nope")
    with pytest.raises(hil_errors().InputError, match="unknown bus preset 'nope'"):
        hil.run(Greedy(), bus="nope")
    with pytest.raises(hil_errors().InputError, match="seed must be a whole number"):
        hil.run(Greedy(), seed=-1)
    with pytest.raises(hil_errors().InputError, match="duration_s must be from"):
        hil.run(Greedy(), duration_s=math.inf)
    with pytest.raises(hil_errors().InputError, match="needs a channel"):
        hil.run_realtime(Greedy(), interface="socketcan")


def hil_errors():
    from canhil import errors

    return errors
