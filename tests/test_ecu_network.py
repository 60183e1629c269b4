"""The loop on networks that are not canhil's: a foreign network (every control message and signal renamed, other
units, no E2E, no echo, no status) tracks as the packaged one within what its signal scaling explains; a public
car's DBC as the restbus meets its response-time bounds; what the network lacks changes only what it must; and
what a run needs of a network is refused, before it starts, when the network cannot give it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canhil import hil
from canhil.bus.presets import BusPreset, get_preset
from canhil.codec.network import open_network
from canhil.control.law import default_controller_path, load_controller
from canhil.control.realloop import RealLoop
from canhil.ecu.budget import loop_delay_budget
from canhil.ecu.faults import FaultPlan
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.ecu.vehicle_ecu import DELIVERED_MEASURE, ECHO_MEASURE
from canhil.errors import ParseError
from canhil.trace.reader import LogReader
from canhil.trace.review import Reviewer
from canhil.vehicle.manoeuvres import get_manoeuvre, reference_denominator
from canhil.vehicle.params import VehicleParams
from foreign_networks import foreign, opendbc

LAWS = ("hinf", "hinf-tracking", "lqr", "lqr-paper")
RAD = 180 / math.pi


@pytest.fixture(scope="module")
def foreign_map(tmp_path_factory):
    return foreign(tmp_path_factory.mktemp("foreign"))


def run(law: str, bus: str | BusPreset = "ideal", network=None, *, trace=None, record=False, offset_s=0.001,
        duration_s=None, faults=()):
    preset = get_preset(bus) if isinstance(bus, str) else bus
    vehicle = VehicleSpec(scenario=get_manoeuvre("slc"), preset=preset, trace=trace, record=record,
                          duration_s=duration_s, faults=FaultPlan.parse(faults))
    controller = ControllerSpec(controller=load_controller(default_controller_path(law)), offset_s=offset_s)
    return simulate(vehicle, controller, network=network)


# -- a foreign network -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("bus", ["ideal", "loaded"])
@pytest.mark.parametrize("law", LAWS)
def test_a_foreign_network_closes_the_loop_with_every_packaged_law(foreign_map, law, bus):
    ours, packaged = run(law, bus, foreign_map).summary, run(law, bus).summary
    assert ours["commands_applied"] >= packaged["commands_applied"] >= 590
    assert ours["fallback_events"] == {"vehicle": 0, "controller": 0}
    assert ours["loop_delay_measure"] == DELIVERED_MEASURE and packaged["loop_delay_measure"] == ECHO_MEASURE
    assert ours["frames"]["YawSensorCluster"] == packaged["frames"]["VDM_Sensors"]
    assert "VDM_Sensors" not in ours["frames"] and ours["saturated_fraction"] is None  # no status: unknown
    # (on the loaded bus a stuff bit more or less can change who wins an arbitration, and lqr-paper runs in its
    # limit cycle there: the scaling bound below is for the ideal bus, where the timing is the frames' own)
    assert ours["rms_yaw_error_deg_s"] == pytest.approx(packaged["rms_yaw_error_deg_s"],
                                                        rel=0.05 if bus == "ideal" else 0.15)


def scaling_bound(law: str, roles, ours, packaged, ours_trace, packaged_trace) -> float:
    """What the foreign network's other signal steps can change in the yaw rate, at any instant (deg/s).

    Each value the controller reads or sends is rounded to its signal's step on both networks: the two roundings
    differ by at most half of each step. The yaw rate r and the reference r_d the law compares it with (from the
    rounded steering request and speed: eq. (50)'s sensitivities) enter the law alike; the force the inner loop
    compares its demand with; the steering command the vehicle applies. The command frames' other content changes
    their stuff bits, so a command may take effect a few microseconds earlier or later (measured from the two
    traces), by its change from the last one (measured from the run). The linearised loop that runs
    (:meth:`RealLoop.error_gains`, at the runs' extreme loop delays) turns these bounded errors into a bound on the
    yaw rate's difference at every instant, which bounds the difference of its RMS and of its peak error.
    """
    a, b = open_network().contract, open_network(roles).contract

    def half(section: str, name: str) -> float:
        return (getattr(a, section).by_name[name].scale + getattr(b, section).by_name[name].scale) / 2

    scenario = get_manoeuvre("slc")
    p = scenario.params_for(VehicleParams())
    steer = max(abs(s.amplitude) for s in scenario.segments)
    denominator = reference_denominator(p.vx, p)
    d_steer = p.vx / denominator  # ∂r_d/∂δ_sw
    d_speed = steer * abs(1 - p.kus * p.vx ** 2) / (denominator * (1 + p.kus * p.vx ** 2))  # |∂r_d/∂vx|
    late = max(abs(packaged_trace[k] - ours_trace[k]) for k in packaged_trace.keys() & ours_trace.keys())
    change = float(np.max(np.abs(np.diff(packaged.series["steer_cmd"]))))
    errors = {"r": half("sensors", "YawRate") + d_steer * half("sensors", "SteerWheelReq")
              + d_speed * half("sensors", "VehSpeed"),
              "fyf": half("chassis", "FyfActual"), "vy": half("chassis", "LatVelocity"),
              "steer": half("command", "SteerAngleCmd"), "late": change}
    cf = load_controller(default_controller_path(law))
    loop = RealLoop.from_file(cf.vehicle, cf.inner, cf.K)
    delays = [s.summary["loop_delay_s"][k] for s in (ours, packaged) for k in ("min_s", "max_s")]
    gains = [loop.error_gains(0.0, tau, late_s=late) for tau in (min(delays), max(delays))]
    return RAD * sum(max(g[k] for g in gains) * e for k, e in errors.items())


def command_ends(trace, frame_id: int) -> dict[int, float]:
    """Each command frame's end of frame, by the controller period it was sent in."""
    return {round((f.timestamp - 0.001) / 0.01): f.timestamp for f in LogReader(trace) if f.can_id == frame_id}


@pytest.mark.parametrize("law", LAWS)
def test_a_foreign_network_tracks_as_the_packaged_one_within_what_its_signal_steps_explain(foreign_map, law,
                                                                                            tmp_path):
    ours = run(law, "ideal", foreign_map, trace=tmp_path / "ours.log", record=True)
    packaged = run(law, "ideal", trace=tmp_path / "packaged.log", record=True)
    bound = scaling_bound(law, foreign_map, ours, packaged, command_ends(tmp_path / "ours.log", 0x1A1),
                          command_ends(tmp_path / "packaged.log", 0x1A1))
    a, b = ours.summary, packaged.summary
    for key in ("rms_yaw_error_deg_s", "peak_yaw_error_deg_s"):
        assert abs(a[key] - b[key]) <= bound, (key, a[key], b[key], bound)
    assert a["rms_yaw_error_deg_s"] != b["rms_yaw_error_deg_s"]  # the other steps did change the run
    assert bound < b["rms_yaw_error_deg_s"]  # and the bound says something: a wrong unit would break it


def test_without_echo_the_vehicle_counts_from_the_newest_sample_it_delivered(foreign_map, tmp_path):
    """On the ideal bus every command is sent a millisecond after the sample, long after its frame arrived: the
    newest sample delivered is the one the controller used. The vehicle's count, the trace's (which sees only the
    frames) and the packaged network's echoed one then agree to a few stuff bits."""
    ours = run("hinf", "ideal", foreign_map, trace=tmp_path / "t.log")
    packaged = run("hinf", "ideal")
    roles = open_network(foreign_map).contract.roles
    db, _ = open_network(roles)
    reviewer = Reviewer(db, bitrate=get_preset("ideal").bitrate, roles=roles)
    for frames in LogReader(tmp_path / "t.log").frame_chunks():
        reviewer.add_all(frames)
    trace = reviewer.result()["loop_delay_s"]
    ecu, echoed = ours.summary["loop_delay_s"], packaged.summary["loop_delay_s"]
    assert trace["count"] == ecu["count"] == ours.summary["commands_applied"]
    assert trace["max"] == pytest.approx(ecu["max_s"], abs=1e-6) and trace["min"] == pytest.approx(ecu["min_s"],
                                                                                                   abs=1e-6)
    assert ecu["max_s"] == pytest.approx(echoed["max_s"], abs=30e-6)
    assert ecu["min_s"] == pytest.approx(echoed["min_s"], abs=30e-6)


# -- a public car's DBC as the restbus -----------------------------------------------------------------------
PRIUS_BUS = BusPreset(name="prius", bitrate=250_000, restbus=True, phasing="synchronous", payload="worst", seed=1)


@pytest.fixture(scope="module")
def prius(tmp_path_factory):
    return opendbc(tmp_path_factory.mktemp("prius"))


def test_a_public_cars_dbc_as_the_restbus_meets_its_response_time_bounds(prius):
    """opendbc's Toyota Prius powertrain bus (26 messages, at 20 ms: it gives no cycle times) with the control
    messages at 10 ms, at 250 kbit/s (86 % worst-case load), every message released together with worst-case
    payloads: each control frame's measured response stays within its analysed worst case and comes within 15 %
    of it, and the measured loop delay (the vehicle's, from the newest sample delivered) stays within the loop's
    bound and reaches 70 % of it. The bound adds the sensor frame's worst response, a full sensor period and the
    command's worst response; a synchronous schedule never lines the three up: the command sent at the sampling
    instant meets the worst burst, but its data are then a period old, not a period plus the sensor's worst
    response."""
    db, contract = open_network(prius)
    budget = loop_delay_budget(db, contract, PRIUS_BUS, sensor_period_s=None, controller_period_s=None,
                               event_triggered=False)
    assert budget.messages == 26 + 3 and budget.schedulable and 0.8 < budget.utilization < 0.9
    s = run("hinf", PRIUS_BUS, prius, offset_s=0.0, duration_s=2.0).summary
    assert s["loop_delay_budget"] == budget.to_dict()
    measured = s["loop_delay_s"]
    assert s["commands_applied"] >= 195 and measured["count"] == s["commands_applied"]
    assert 0.7 * budget.total_s <= measured["max_s"] <= budget.total_s
    for name, wcrt in ((contract.sensors.name, budget.sensor_wcrt_s), (contract.command.name, budget.command_wcrt_s)):
        observed = s["response_s"][name]["max_s"]
        assert 0.85 * wcrt <= observed <= wcrt, (name, observed, wcrt)
    assert s["frames"]["KINEMATICS"] == 100 and "LatCtrlSensors" not in s["frames"]


# -- what the network lacks ------------------------------------------------------------------------------------
def test_a_command_of_force_alone_steers_through_the_vehicles_own_force_loop(tmp_path):
    roles = foreign(tmp_path, command='front_force = "ForceReqKn"\n')
    ours, packaged = run("hinf-tracking", "ideal", roles).summary, run("hinf-tracking", "ideal").summary
    assert ours["commands_applied"] >= 590 and ours["fallback_events"]["vehicle"] == 0
    assert ours["max_abs_fyf_demand_n"] == pytest.approx(packaged["max_abs_fyf_demand_n"], abs=1.0)
    # the force loop closes on the forces the vehicle measures, not on frames a period old: it tracks no worse
    assert ours["rms_yaw_error_deg_s"] <= 1.1 * packaged["rms_yaw_error_deg_s"]


def test_a_command_of_angle_alone_leaves_the_demand_unknown(tmp_path):
    roles = foreign(tmp_path, command='steer_angle = "WheelAngleReqDeg"\n')
    s = run("hinf", "ideal", roles).summary
    assert s["commands_applied"] >= 590
    assert s["max_abs_fyf_demand_n"] is None and s["commands_over_limit"] is None and s["u_max_n"] is None


def test_without_a_status_the_controller_falls_silent_and_the_vehicle_times_out(foreign_map):
    """Sensor frames stop for 0.3 s: the controller cannot say FALLBACK, so it sends nothing; the vehicle steers
    with the driver after its 50 ms timeout and takes the commands again when they come back."""
    s = run("hinf", "ideal", foreign_map, faults=("YawSensorCluster:drop:2.0-2.3",)).summary
    assert s["controller"]["commands_withheld"] >= 25 and s["controller"]["fallback_events"] == 1
    assert s["fallback_events"]["vehicle"] == 1
    assert s["commands_applied"] >= 560


def test_without_a_chassis_message_a_law_that_needs_one_is_refused_and_a_force_command_runs(tmp_path):
    text = foreign(tmp_path).read_text()
    start, end = text.index("[chassis]"), text.index("[command]")
    (tmp_path / "angle.toml").write_text(text[:start] + text[end:])
    with pytest.raises(ParseError, match=r"angle\.toml: chassis: law hinf steers through the force loop of eq\. "
                                         r"\(49\), which needs the measured front force"):
        run("hinf", "ideal", tmp_path / "angle.toml")
    with pytest.raises(ParseError, match="chassis: law lqr needs the lateral velocity vy"):
        run("lqr", "ideal", tmp_path / "angle.toml")
    force = text[:start] + text[end:].replace('steer_angle = "WheelAngleReqDeg"\n', "")
    (tmp_path / "force.toml").write_text(force)
    s = run("hinf", "ideal", tmp_path / "force.toml").summary
    assert s["commands_applied"] >= 590 and "ChassisState" not in s["frames"]


# -- refused before anything runs ----------------------------------------------------------------------------
def test_a_signal_too_narrow_for_the_loop_is_refused_with_both_ranges(tmp_path):
    roles = foreign(tmp_path)
    dbc = roles.with_suffix(".dbc")
    dbc.write_text(dbc.read_text(encoding="cp1252").replace(
        ' SG_ YawRateDeg : 0|16@1- (0.01,0) [-327.68|327.67] "deg/s"',
        ' SG_ YawRateDeg : 0|16@1- (0.01,0) [-5|5] "deg/s"'), encoding="cp1252")
    trace = tmp_path / "t.log"
    with pytest.raises(ParseError) as caught:
        run("hinf", "ideal", roles, trace=trace)
    # the reference's peak at 1.5° and 30 m/s, 30·0.02618/(2.7·(1 + 0.002·30²)) = 0.1039 rad/s, is above the
    # car's largest yaw rate there, mu·g/vx = 0.0981 rad/s (full lock would give 30·tan(0.35)/2.7): 1.5 × 0.1039
    assert str(caught.value) == (
        f"{roles}:6: sensors.yaw_rate: signal 'YawRateDeg' carries -0.08727 to 0.08727 rad/s (-5 to 5 deg/s), too "
        "narrow for the -0.1558 to 0.1558 rad/s the loop needs (1.5 x the larger of the reference's peak and the "
        "car's largest yaw rate)")
    assert not trace.exists()  # nothing ran


def test_a_command_that_cannot_be_sent_at_its_period_on_the_bus_is_refused(tmp_path):
    roles = foreign(tmp_path)
    roles.write_text(roles.read_text().replace('[command]\nmessage = "SteerCommand"\n',
                                               '[command]\nmessage = "SteerCommand"\nperiod_ms = 1\n'))
    with pytest.raises(ParseError, match=r"foreign\.toml:20: command\.period_ms: message 'SteerCommand' \(8 bytes, "
                                         r"135 bits at worst\) cannot be sent every 1 ms on bus loaded "
                                         r"\(125000 bit/s\): its worst-case response time is unbounded with only "
                                         r"the control messages on the bus \(they alone load it to 130 %\)"):
        run("hinf", "loaded", roles)


def test_a_sample_time_that_wraps_within_the_loop_delay_is_refused(tmp_path):
    roles = foreign(tmp_path)
    dbc = roles.with_suffix(".dbc")
    dbc.write_text(dbc.read_text(encoding="cp1252").replace(
        ' SG_ SensorQualifier : 48|2@1+ (1,0) [0|3] "" LCC',
        ' SG_ Tick : 48|4@1+ (1,0) [0|15] "ms" LCC').replace(
        ' SG_ ForceReqKn : 16|16@1- (0.001,0) [-32.768|32.767] "kN" VDM',
        ' SG_ ForceReqKn : 16|16@1- (0.001,0) [-32.768|32.767] "kN" VDM\n SG_ TickEcho : 32|4@1+ (1,0) [0|15] "ms" '
        'VDM'), encoding="cp1252")
    roles.write_text(roles.read_text().replace('lat_accel = "LatAccelG"\n', 'lat_accel = "LatAccelG"\n'
                                               'sample_time = "Tick"\n').replace(
        'front_force = "ForceReqKn"\n', 'front_force = "ForceReqKn"\necho = "TickEcho"\n'))
    assert run("hinf", "ideal", roles).summary["loop_delay_measure"] == ECHO_MEASURE  # 16 ms: enough here
    with pytest.raises(ParseError, match=r"sensors\.sample_time: signal 'Tick' wraps every 16 ms, within the "
                                         r"worst-case loop delay of 25\.656 ms"):
        run("hinf", "loaded", roles)


# -- the user's controller on the user's network --------------------------------------------------------------
class _Pi:
    """A PI yaw-rate controller written against canhil.hil, returning the force by its role's name; it keeps the
    inputs of its last step."""

    period_s = 0.01

    def __init__(self) -> None:
        self.integral, self.seen = 0.0, {}

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, t_s, inputs):
        self.seen = dict(inputs)
        error = inputs["yaw_rate"] - hil.yaw_rate_reference(inputs["steer_request"], inputs["speed"])
        self.integral += error * self.period_s
        return {"front_force": -30_000.0 * error - 200_000.0 * self.integral}


def test_a_users_controller_runs_on_a_foreign_network_under_roles_canhils_and_the_dbcs_names(foreign_map):
    ours, packaged = _Pi(), _Pi()
    a = hil.run(ours, bus="ideal", network=foreign_map)
    b = hil.run(packaged, bus="ideal")
    assert a.metrics["commands_applied"] >= 590 and a.verdict.passed
    assert a.metrics["rms_yaw_error_deg_s"] == pytest.approx(b.metrics["rms_yaw_error_deg_s"], rel=0.05)
    seen = ours.seen
    assert seen["yaw_rate"] == seen["YawRate"] and seen["speed"] == seen["VehSpeed"]
    assert seen["YawRateDeg"] == pytest.approx(seen["YawRate"] * RAD, rel=1e-12)  # the DBC's name, in deg/s
    assert seen["VehicleSpeedKmh"] == pytest.approx(seen["VehSpeed"] * 3.6, rel=1e-12)
    assert seen["FrontForceKn"] == pytest.approx(seen["FyfActual"] / 1000, rel=1e-12)
    assert "YawRateDeg" not in packaged.seen and packaged.seen["yaw_rate"] == packaged.seen["YawRate"]
    assert "SampleTime" not in seen and "SensorQualifier" not in seen  # bookkeeping, and a signal of no role
