"""The laws closed around the real plant (canhil.vehicle.plant) with a lumped loop delay.

The controller runs at a 10 ms task period on measurements ``delay`` old (sensor and actuator delays lumped,
as in the design), so the inner force loop also sees a delayed Fyf, as it will over CAN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from canhil.control.inner import default_inner, make_inner_loop
from canhil.control.law import LAWS, ControllerFile, PiLaw, default_controller_path, load_controller
from canhil.vehicle.manoeuvres import get_manoeuvre, yaw_rate_reference
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import Plant

PERIOD = 0.01


@dataclass
class Run:
    t: np.ndarray
    r: np.ndarray
    r_d: np.ndarray
    fyf: np.ndarray  # actual front force
    demand: np.ndarray  # clamped Fyf demand held by the controller

    def rms_yaw_error_deg(self) -> float:
        return math.degrees(float(np.sqrt(np.mean((self.r - self.r_d) ** 2))))

    def after(self, t0: float) -> np.ndarray:
        return self.t >= t0


def simulate(cf: ControllerFile, scenario: str = "slc", *, delay: float = 0.02, extra: float = 0.0,
             inner: dict | None = None) -> Run:
    man = get_manoeuvre(scenario)
    params = man.params_for(VehicleParams())
    law = PiLaw(cf)
    loop = make_inner_loop(inner or cf.inner, cf_front=params.cf, lf=params.lf, delta_max=params.steer_max)
    plant = Plant(params)
    lag, every = round(delay / params.dt), round(PERIOD / params.dt)
    history, rows, demand = [], [], 0.0
    for k in range(round((man.duration + extra) / params.dt) + 1):
        t = k * params.dt
        plant.advance_to(t)
        out = plant.outputs()
        history.append(out)
        if k % every == 0:
            seen = history[max(0, k - lag)]
            r_ref = yaw_rate_reference(man.steer(max(0, k - lag) * params.dt), seen.vx, params)
            step = law.update(seen.r, r_ref, seen.vy if cf.needs_vy else None, PERIOD)
            demand = step.fyf_demand
            fyf_seen = seen.fyf if k >= lag else None
            plant.set_steer_command(loop.update(demand, fyf_seen, seen.r, seen.vy, seen.vx, PERIOD))
        rows.append((t, out.r, yaw_rate_reference(man.steer(t), out.vx, params), out.fyf, demand))
    return Run(*np.array(rows).T)


@pytest.fixture(scope="module")
def controllers() -> dict[str, ControllerFile]:
    return {law: load_controller(default_controller_path(law)) for law in LAWS}


def test_inner_force_loop_is_well_damped_around_the_plant(controllers):
    run = simulate(controllers["hinf"], "slc")
    assert float(np.sqrt(np.mean((run.fyf - run.demand) ** 2))) < 0.06 * controllers["hinf"].u_max
    assert np.all(np.abs(run.demand) <= controllers["hinf"].u_max)
    assert np.max(np.abs(run.fyf[run.after(5.0)])) < 30.0  # settled after the manoeuvre, no ringing


@pytest.mark.parametrize(("p2_cf", "overshoot"), [(12.0, False), (60.0, True)])
def test_force_step_settles_without_overshoot_at_the_default_gains(p2_cf, overshoot):
    # A 500 N demand step on the moving car, Fyf seen two periods late: the default integral rate
    # (p2·Cf = 12/s) rises without overshoot; five times faster rings (so the check can tell).
    params = VehicleParams()
    settings = {**default_inner(params.cf), "p2": p2_cf / params.cf}
    loop = make_inner_loop(settings, cf_front=params.cf, lf=params.lf)
    plant, history, force = Plant(params), [], []
    for k in range(40):
        plant.advance_to(k * PERIOD)
        history.append(plant.outputs())
        seen = history[k - 2] if k >= 2 else None
        plant.set_steer_command(loop.update(500.0, seen.fyf if seen else None, 0.0, None, params.vx, PERIOD))
        force.append(history[-1].fyf)
    force = np.array(force)
    assert (force.max() > 1.2 * 500.0) == overshoot
    if not overshoot:
        assert np.argmax(force >= 450.0) * PERIOD < 0.25  # 90 % within 250 ms


def test_hinf_law_tracks_better_than_no_yaw_control_and_stays_in_the_limit(controllers):
    for scenario in ("slc", "dlc"):
        run = simulate(controllers["hinf"], scenario)
        uncontrolled = math.degrees(float(np.sqrt(np.mean(run.r_d**2))))  # r = 0 tracks nothing
        assert run.rms_yaw_error_deg() < 0.8 * uncontrolled
        assert np.max(np.abs(run.demand)) < controllers["hinf"].u_max


def test_bryson_lqr_does_not_oscillate_at_20ms(controllers):
    run = simulate(controllers["lqr"], "slc", extra=2.0)
    assert run.rms_yaw_error_deg() < 0.5
    assert np.max(np.abs(run.demand[run.after(6.0)])) < 100.0


def test_paper_like_lqr_falls_into_a_saturated_limit_cycle_at_20ms(controllers):
    run = simulate(controllers["lqr-paper"], "slc", extra=2.0)
    tail = run.demand[run.after(6.0)]  # steering ended at 4 s
    assert np.mean(np.abs(tail) >= controllers["lqr-paper"].u_max - 1e-9) > 0.5
    crossings = np.count_nonzero(np.diff(np.sign(tail)) != 0)
    assert crossings / 2.0 / 2.0 > 2.0  # cycles per second over the last 2 s: it persists


def test_tracking_design_tracks_within_20_percent_and_the_limits(controllers):
    tracking = controllers["hinf-tracking"]
    assert tracking.certificate["ok"] and tracking.verification["ok"]
    for scenario in ("slc", "dlc"):
        base, better = simulate(controllers["hinf"], scenario), simulate(tracking, scenario)
        assert better.rms_yaw_error_deg() <= 0.5 * base.rms_yaw_error_deg()
        assert np.max(np.abs(better.r - better.r_d)) <= 0.2 * np.max(np.abs(better.r_d))
        assert np.max(np.abs(better.demand)) <= tracking.u_max
