"""The multi-body plant against the library it comes from (commonroad-vehicle-models), against the physics, and
against the single-track plant where the two must agree.

The library's Python functions are the reference: ``vehicle_dynamics_mb`` evaluated by the library itself, and
integrated by scipy's ``solve_ivp`` at tight tolerances (:mod:`canhil.vehicle.mb_library`).
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from canhil._core import actuator_step, mb_derivatives

from canhil.errors import InputError
from canhil.vehicle.manoeuvres import MANOEUVRES
from canhil.vehicle.mb_library import actuator_rate, library_derivatives, library_params, reference_run
from canhil.vehicle.mb_params import LIBRARY_SETS, SET_NAMES, MbParams, library_set, mb_params, static_axle_loads
from canhil.vehicle.multibody import CRUISE_KI, CRUISE_KP, STEP_S, MultiBodyPlant, initial_state
from canhil.vehicle.params import G, VehicleParams
from canhil.vehicle.plant import Plant
from canhil.vehicle.plants import PlantSpec, make_plant, parse_plant

PAPER_CAR = VehicleParams()


def plant_for(name: str = "paper", vehicle: VehicleParams = PAPER_CAR, vx: float = 30.0, **kw) -> MultiBodyPlant:
    return MultiBodyPlant(vehicle, mb_params(name, vehicle), vx=vx, **kw)


def random_states(mb: MbParams, n: int, seed: int) -> list[tuple[list[float], list[float]]]:
    """States around a cornering car (every state perturbed), with random inputs."""
    rnd = random.Random(seed)
    base = initial_state(mb, 25.0)[:29]
    base[2], base[5], base[10] = 0.02, 0.1, 0.3
    out = []
    for _ in range(n):
        x = [v + rnd.gauss(0.0, 1e-2) * (1.0 + abs(v)) for v in base]
        out.append((x, [rnd.uniform(-0.5, 0.5), rnd.uniform(-5.0, 5.0)]))
    return out


@pytest.mark.parametrize("name", SET_NAMES)
def test_compiled_derivatives_are_the_librarys_bit_for_bit(name: str) -> None:
    mb = mb_params(name, PAPER_CAR)
    reference = library_derivatives(mb)
    row = mb.core_row()
    for x, u in random_states(mb, 300, seed=len(name)):
        assert list(mb_derivatives(row, x, u[0], u[1])) == reference(x, u)


def test_per_axle_tyres_run_the_librarys_code_unchanged_when_both_axles_share_one() -> None:
    mb = mb_params("bmw-320i", PAPER_CAR)
    plain, per_axle = library_derivatives(mb, per_axle=False), library_derivatives(mb, per_axle=True)
    for x, u in random_states(mb, 50, seed=7):
        assert per_axle(x, u) == plain(x, u)


def test_the_paper_car_has_the_papers_mass_geometry_loads_and_cornering_stiffnesses() -> None:
    mb = mb_params("paper", PAPER_CAR)
    body, bmw = mb.body, library_set("bmw-320i")["body"]
    assert body["m"] == PAPER_CAR.m and body["I_z"] == PAPER_CAR.iz
    assert body["m_uf"] == bmw["m_uf"] and body["m_s"] == pytest.approx(PAPER_CAR.m - 2 * bmw["m_uf"])
    assert body["a"] + body["b"] == pytest.approx(PAPER_CAR.l)
    # the whole car's centre of mass is the paper's: its static axle loads are m·g·lr/l and m·g·lf/l
    assert static_axle_loads(body) == pytest.approx((PAPER_CAR.fzf, PAPER_CAR.fzr), rel=1e-12)
    assert mb.cornering_stiffness() == pytest.approx((PAPER_CAR.cf, PAPER_CAR.cr0), rel=1e-12)
    assert body["T_f"] == body["T_r"] == 2 * PAPER_CAR.half_track
    assert body["K_sf"] == bmw["K_sf"] and body["I_Phi_s"] == bmw["I_Phi_s"]  # the rest is the BMW's
    car = mb.single_track(PAPER_CAR)  # its single-track equivalent (the floor's car) is the paper's
    for field in ("m", "iz", "lf", "lr", "half_track", "cf", "cr0", "mu"):
        assert getattr(car, field) == pytest.approx(getattr(PAPER_CAR, field), rel=1e-12)
    # the slope of the library's own tyre formula at the static load is the paper's stiffness, per axle
    import vehiclemodels.utils.tire_model as tyres

    for axle, c, fz in (("front", PAPER_CAR.cf, PAPER_CAR.fzf), ("rear", PAPER_CAR.cr0, PAPER_CAR.fzr)):
        tyre = library_params(mb, axle).tire
        h = 1e-7
        slope = 2 * (tyres.formula_lateral(h, 0.0, fz / 2, tyre)[0] - tyres.formula_lateral(-h, 0.0, fz / 2, tyre)[0])
        assert -slope / (2 * h) == pytest.approx(c, rel=1e-6)


def test_the_road_scales_the_tyres_friction_and_the_library_sets_are_otherwise_as_they_are() -> None:
    for name in LIBRARY_SETS:
        raw = library_set(name)
        on_dry = mb_params(name, PAPER_CAR.replace(mu=raw["front"]["p_dy1"]))
        assert on_dry.groups == raw
        icy = mb_params(name, PAPER_CAR.replace(mu=0.3))
        assert icy.groups["front"]["p_dy1"] == pytest.approx(0.3)
        assert icy.groups["body"] == raw["body"]


def rk4_in_python(plant: MultiBodyPlant, t_end: float) -> list[float]:
    """The plant's step written again in Python around the library's function: the actuator solved exactly,
    the speed controller's law, the same RK4 combination (single-track plant's), the last step shortened."""
    f = library_derivatives(plant.mb)
    core = plant._core
    lag, rate, target = core.steer_lag, core.steer_rate, core.target
    x, t = list(plant.state), plant.t

    def stage(time: float, s: list[float]) -> list[float]:
        v_error = core.v0 + core.accel * time - s[3]
        u = [actuator_rate(s[2], target, lag, rate), core.accel + CRUISE_KP * v_error + CRUISE_KI * s[29]]
        return [*f(s[:29], u), v_error]

    while t < t_end:
        h = STEP_S if t_end - t > STEP_S + 1e-12 else t_end - t
        dh, d1 = actuator_step(x[2], target, 0.5 * h, lag, rate), actuator_step(x[2], target, h, lag, rate)
        k1 = stage(t, x)
        x2 = [a + 0.5 * h * b for a, b in zip(x, k1)]
        x2[2] = dh
        k2 = stage(t + 0.5 * h, x2)
        x3 = [a + 0.5 * h * b for a, b in zip(x, k2)]
        x3[2] = dh
        k3 = stage(t + 0.5 * h, x3)
        x4 = [a + h * b for a, b in zip(x, k3)]
        x4[2] = d1
        k4 = stage(t + h, x4)
        w = h / 6.0
        x = [a + w * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
        x[2] = d1
        t = t + h if h == STEP_S else t_end
    return x


@pytest.mark.parametrize("name", ["paper", "bmw-320i"])
def test_the_compiled_rk4_step_is_the_librarys_derivatives_stepped_bit_for_bit(name: str) -> None:
    a, b = plant_for(name), plant_for(name)
    for t, demand in ((0.0123, 0.02), (0.05, -0.01), (0.0507, 0.0), (0.2, 0.03)):
        for p in (a, b):
            p.set_steer_command(demand)
        expected = rk4_in_python(b, t)
        a.advance_to(t)
        assert list(a.state) == expected
        b.state = expected
        b._core.t = t


def commands(name: str, period: float = 0.01) -> list[tuple[float, float]]:
    man = MANOEUVRES[name]
    return [(k * period, man.steer(k * period)) for k in range(round(man.duration / period) + 1)]


# Largest differences from the library integrated by LSODA (rtol 1e-10; Radau gives the same to 1e-12), measured
# at the 1 ms step (benchmarks/mb_integration.py). The paper's car: about 1e-9 rad/s in yaw rate, 1e-8 m/s in vy,
# 5e-9 m/s in vx, 4e-10 rad in roll (RK4's fourth order: the right-hand side is smooth). The library's cars keep
# the offsets it switches with the camber's sign (see canhil.vehicle.mb_params): the right-hand side jumps there
# and RK4's error at a jump is first order in the step: 8e-5 rad/s in yaw rate (0.06 % of its peak), 1e-3 m/s
# in vy, 7e-5 m/s in vx, 6e-5 rad in roll in the single lane change.
INDEX = {"r": 5, "vy": 10, "vx": 3, "roll": 6}
TOLERANCE = {"paper": {"r": 2e-8, "vy": 2e-7, "vx": 1e-7, "roll": 1e-8},
             "bmw-320i": {"r": 2e-4, "vy": 2e-3, "vx": 2e-4, "roll": 2e-4}}


@pytest.mark.slow
@pytest.mark.parametrize(("name", "manoeuvre"), [("paper", "slc"), ("paper", "dlc"), ("paper", "step"),
                                                 ("bmw-320i", "slc")])
def test_the_plant_follows_the_library_integrated_by_scipy(name: str, manoeuvre: str) -> None:
    man = MANOEUVRES[manoeuvre]
    vehicle = man.params_for(PAPER_CAR)
    plant = MultiBodyPlant(vehicle, mb_params(name, vehicle), vx=man.vx)
    fresh = MultiBodyPlant(vehicle, mb_params(name, vehicle), vx=man.vx)
    steps = commands(manoeuvre)
    reference = np.array([state for _, state in reference_run(fresh, steps)])
    ours = []
    for t, demand in steps:
        plant.advance_to(t)
        ours.append(plant.state)
        plant.set_steer_command(demand)
    ours = np.array(ours)
    assert plant.event is None
    for what, tol in TOLERANCE[name].items():
        assert np.abs(ours[:, INDEX[what]] - reference[:, INDEX[what]]).max() < tol, what
    assert np.ptp(ours[:, 3]) > 1e-3  # the speed is no longer constant


def step_steer(plant, delta: float, duration: float = 8.0, start: float = 0.5) -> dict[str, float]:
    for k in range(round(duration * 1000) + 1):
        t = k / 1000
        plant.advance_to(t)
        plant.set_steer_command(delta if t >= start else 0.0)
        if k == round((start + 0.2) * 1000):
            early = plant.outputs().r
    return {"early": early, "steady": plant.outputs().r}


def test_on_a_gentle_step_steer_mb_and_st_agree_as_far_as_the_physics_says() -> None:
    """The paper's car on both plants, 0.1° step steer on μ = 0.3 (ay ≈ 0.2 m/s²: the tyres are linear).

    Expected: 0.2 s after the step, before the body has rolled, the yaw rates agree within 1 % (same mass, yaw
    inertia, centre of mass and axle cornering stiffnesses). In steady state MB has the body's roll, and its
    tyres' camber terms (p_hy3, p_vy3, with the suspension's camber change D_f, D_r) turn the roll into lateral
    force: MB's yaw gain is higher, by 4-6 % here. Without those terms the rest of what MB adds — load transfer
    (PAC2002's cornering stiffness is proportional to the load, so it cancels across an axle in the linear
    range), the unsprung masses and the compliant joints (in series: no force of their own in steady state) —
    leaves the steady yaw gain within 1 % of the single-track plant's."""
    delta = math.radians(0.1)
    st = step_steer(Plant(PAPER_CAR), delta)
    mb = step_steer(plant_for(), delta)
    groups = {k: dict(v) for k, v in mb_params("paper", PAPER_CAR).groups.items()}
    for axle in ("front", "rear"):
        groups[axle].update(p_hy3=0.0, p_vy3=0.0)
    no_camber = step_steer(MultiBodyPlant(PAPER_CAR, MbParams("no camber", 0.3, groups), vx=30.0), delta)
    assert mb["early"] / st["early"] == pytest.approx(1.0, abs=0.01)
    assert no_camber["steady"] / st["steady"] == pytest.approx(1.0, abs=0.01)
    assert 1.04 < mb["steady"] / st["steady"] < 1.06


def test_roll_and_load_transfer_follow_the_suspension_and_the_moment_balance() -> None:
    """Steady cornering at ay ≈ 0.5 m/s²: the roll angle is the sprung mass's roll moment over the roll
    stiffness (springs and anti-roll torsion in series with the tyres' vertical stiffness), and the lateral
    load transfer balances the masses' moment about the ground (their heights, and the sprung mass moved over
    by its roll)."""
    plant = plant_for()
    step_steer(plant, math.radians(0.25))
    b, body = plant.body(), plant.mb.body
    ay = plant.outputs().ay
    T = body["T_f"]
    springs = (body["K_sf"] + body["K_sr"]) * T * T / 2 + body["K_tsf"] + body["K_tsr"]
    tyres = 2 * body["K_zt"] * T * T / 2
    roll_stiffness = 1 / (1 / springs + 1 / tyres)
    assert abs(b.roll) == pytest.approx(body["m_s"] * body["h_s"] * abs(ay) / roll_stiffness, rel=0.15)
    moment = (body["m_s"] * body["h_s"] + (body["m_uf"] + body["m_ur"]) * body["R_w"]) * abs(ay) \
        + body["m_s"] * G * body["h_s"] * abs(b.roll)
    transfer = abs((b.fz_lf - b.fz_rf) + (b.fz_lr - b.fz_rr))
    assert transfer == pytest.approx(2 * moment / T, rel=0.05)
    assert b.fz_lf + b.fz_rf + b.fz_lr + b.fz_rr == pytest.approx(body["m"] * G, rel=1e-3)


def test_the_actuator_stays_in_front_and_its_limits_combine_with_the_librarys() -> None:
    """On the paper's car the actuator's own limits hold (the library's are set to them), so the road-wheel
    angle is the single-track plant's to the bit; the BMW's library limit (0.4 rad/s) is below the actuator's
    (1 rad/s), so it ramps at 0.4 rad/s; the angle limit is the smaller one (the actuator's 0.35 rad)."""
    st, mb = Plant(PAPER_CAR), plant_for()
    for p in (st, mb):
        p.set_steer_command(0.2)
        p.advance_to(0.05)
    assert mb.outputs().delta == st.outputs().delta == pytest.approx(0.05, rel=1e-12)
    bmw = plant_for("bmw-320i")
    bmw.set_steer_command(0.2)
    bmw.advance_to(0.05)
    assert bmw.outputs().delta == pytest.approx(0.4 * 0.05, rel=1e-12)
    bmw.set_steer_command(1.0)
    bmw.advance_to(1.5)
    assert bmw.outputs().delta == pytest.approx(PAPER_CAR.steer_max, abs=1e-12)
    assert bmw.outputs().delta_cmd == 1.0


def test_the_cruise_controller_holds_the_scenarios_speed() -> None:
    plant = plant_for()
    step_steer(plant, math.radians(0.5), duration=6.0, start=0.5)
    assert plant.vx == pytest.approx(30.0, abs=0.01)  # in a steady turn the tyres' drag is balanced
    ramp = plant_for(vx=20.0, accel=0.5)
    ramp.advance_to(8.0)
    assert ramp.vx == pytest.approx(24.0, abs=0.01)


def test_the_start_is_at_rest_on_the_springs() -> None:
    mb = mb_params("paper", PAPER_CAR)
    f = library_derivatives(mb)(initial_state(mb, 30.0)[:29], [0.0, 0.0])
    vertical = [f[i] for i in (12, 17, 22, 7, 14, 19)]  # heave, unsprung heaves and rolls: accelerations
    assert max(abs(v) for v in vertical) < 1e-9
    plant = plant_for()  # and the body stays where it is (the library's start drops it 17 mm onto its springs)
    z0 = plant.state[11]
    plant.advance_to(1.0)
    assert abs(plant.state[11] - z0) < 1e-4


# -- the plant's valid range and bad names -------------------------------------------------------------------
def test_a_wheel_lifting_off_is_an_event_with_its_time_and_the_state_stays_valid() -> None:
    dry = PAPER_CAR.replace(mu=1.0)
    plant = plant_for("vw-vanagon", dry)
    for k in range(3001):
        plant.advance_to(k / 1000)
        plant.set_steer_command(0.35 if k > 500 else 0.0)
    event = plant.event
    assert event is not None and "lift-off" in event.what and 0.5 < event.t_s < 1.5
    assert plant.t == 3.0  # time went on; the state stayed at the last valid one
    assert all(math.isfinite(v) for v in plant.state)
    assert min(plant.body()[2:]) > 0.0


def test_speed_near_standstill_and_a_state_that_is_not_finite_are_events() -> None:
    slow = plant_for(vx=1.5, accel=-0.5)
    slow.advance_to(3.0)
    assert slow.event is not None and "below 1 m/s" in slow.event.what and slow.event.t_s < 1.1
    broken = plant_for()
    state = list(broken.state)
    state[6] = math.nan
    broken.state = state
    broken.advance_to(0.01)
    assert broken.event.what == "the state is no longer finite" and broken.event.t_s == pytest.approx(0.001)


@pytest.mark.parametrize(("text", "error", "match"), [
    ("mb:porsche", InputError, r"unknown MB vehicle set 'porsche' \(known: paper, ford-escort, bmw-320i"),
    ("kinematic", InputError, r"unknown plant kind 'kinematic' \(known: st, mb, or a FILE.fmu\)"),
    ("st:bmw-320i", InputError, "takes no vehicle set"),
    ("fmu", InputError, "an FMU plant is a path FILE.fmu"),
])
def test_bad_plant_names_are_one_line_errors(text: str, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        parse_plant(text)


def test_plant_names() -> None:
    assert parse_plant("mb") == PlantSpec("mb", "paper") and parse_plant("mb").text == "mb:paper"
    assert parse_plant("st").text == "st" and parse_plant("mb:bmw-320i").vehicle_set == "bmw-320i"
    plant = make_plant(parse_plant("mb:ford-escort"), PAPER_CAR, MANOEUVRES["slc"])
    assert plant.mb.body == library_set("ford-escort")["body"]
    with pytest.raises(InputError, match="at least 1"):
        plant_for(vx=0.5)
    with pytest.raises(InputError, match="cannot be imposed"):
        plant.set_vx(20.0)
