"""FMU plants (``--plant FILE.fmu``): FMUs made here by a third-party exporter (pythonfmu), run by canhil's FMU
adapter (fmpy) as the vehicle ECU's plant.

* canhil's own single-track plant written again in an FMU (``tests/data/fmus/single_track.py``, nothing of canhil
  inside) gives ``--plant st``'s run: the same equations in the same RK4 steps, so the runs differ by rounding.
* the library's CommonRoad single-track model in an FMU (``tests/data/fmus/commonroad_st.py``) gives the same
  model integrated natively here, the same way (RK4 over each step, canhil's actuator rate held).
* a probe FMU that echoes what it is given shows the co-simulation itself: the angle at each step's start, the
  actuator's mean rate over it, the imposed speed, the steps' lengths and communication points.
* bad FMUs and bad mapping files are one-line errors; an FMU that fails or gives NaN mid-run is a plant event
  that ends the run cleanly.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

import canhil.hil as hil
from canhil.bus.presets import get_preset
from canhil.cli import main
from canhil.codec.dbc import default_dbc_path
from canhil.errors import FileAccessError, FmuError, InputError
from canhil.vehicle.manoeuvres import MANOEUVRES, Manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import make_plant, parse_plant

DATA = Path(__file__).parent / "data" / "fmus"

# What "float noise" is here: the FMU and the compiled plant evaluate the same equations in the same RK4 steps in
# IEEE double, in another order of operations (each rounding is ~1e-16 of the value); over a run's ~10^4 steps
# through a stable loop the figures were measured to agree to ~1e-15 relative. 1e-9 is far above that and far below
# any difference of substance: a command taking effect 1 µs later moves the RMS error by ~1e-5 relative.
RTOL = 1e-9

PROBE = '''
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Probe(Fmi2Slave):
    """Echoes what canhil gives it: its outputs are the inputs of the step just taken and the step's end."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.angle = self.rate = self.cmd = self.grade = 0.0
        self.speed = 30.0
        self.speed0, self.mu = 20.0, 1.0
        self.o_angle = self.o_rate = self.o_time = self.o_cmd = 0.0
        self.o_speed = self.o_own_speed = self.o_mu = 0.0
        for name in ("angle", "rate", "cmd", "speed", "grade"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("speed0", "mu"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        for name in ("o_angle", "o_rate", "o_time", "o_cmd", "o_speed", "o_own_speed", "o_mu"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.o_own_speed, self.o_mu, self.o_speed = self.speed0, self.mu, self.speed

    def do_step(self, current_time, step_size):
        self.o_angle, self.o_rate, self.o_cmd, self.o_speed = self.angle, self.rate, self.cmd, self.speed
        self.o_time = current_time + step_size
        return True
'''
# A linear single-track car behind canhil's actuator, the same equations exported for FMI 2.0 (pythonfmu) and FMI
# 3.0 (pythonfmu3); an FMI 3 FMU asks to end the simulation from stop_after_s on.
LINEAR_CAR = {
    "pythonfmu": ("from pythonfmu import Fmi2Causality as C, Fmi2Slave, Fmi2Variability as V, Real as Num",
                  "True", ""),
    "pythonfmu3": ("from pythonfmu3 import Fmi3Causality as C, Fmi3Slave, Fmi3StepResult, Fmi3Variability as V, "
                   "Float64 as Num",
                   "Fmi3StepResult(terminateSimulation=current_time >= self.stop_after_s)",
                   'self.register_variable(Num("time", causality=C.independent, variability=V.continuous))'),
}
LINEAR_SOURCE = '''
{imports}


class {name}({base}):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.SteerAngleActual, self.VehSpeed, self.stop_after_s = 0.0, 30.0, 1e9
        self.LatVelocity = self.YawRate = self.LatAccel = self.FyfActual = 0.0
        {time}
        for name in ("SteerAngleActual", "VehSpeed"):
            self.register_variable(Num(name, causality=C.input))
        self.register_variable(Num("stop_after_s", causality=C.parameter, variability=V.fixed))
        for name in ("LatVelocity", "YawRate", "LatAccel", "FyfActual"):
            self.register_variable(Num(name, causality=C.output))

    def slopes(self, vy, r):
        m, iz, lf, lr, cf, cr, vx = 1500.0, 2500.0, 1.3, 1.4, 36261.0, 45000.0, self.VehSpeed
        self.FyfActual = cf * (self.SteerAngleActual - (vy + lf * r) / vx)
        fyr = cr * (lr * r - vy) / vx
        self.LatAccel = (self.FyfActual + fyr) / m
        return self.LatAccel - vx * r, (lf * self.FyfActual - lr * fyr) / iz

    def do_step(self, current_time, step_size):
        h = step_size / 4
        for _ in range(4):
            dvy, dr = self.slopes(self.LatVelocity, self.YawRate)
            self.LatVelocity, self.YawRate = self.LatVelocity + h * dvy, self.YawRate + h * dr
        self.slopes(self.LatVelocity, self.YawRate)
        return {result}
'''

# the probe behind canhil's actuator at an imposed speed: its echoes read back through the plant's outputs
PROBE_MAP = {"inputs": {"SteerAngleActual": "angle", "SteerRate": "rate", "VehSpeed": "speed"},
             "outputs": {"YawRate": "o_angle", "LatAccel": "o_rate", "FyfActual": "o_time", "LatVelocity": "o_speed"},
             "parameters": {"cmd": 0.0, "grade": 0.0}}


def build(folder: Path, source: Path, exporter: str = "pythonfmu") -> Path:
    subprocess.run([sys.executable, "-m", exporter, "build", "-f", str(source), "-d", str(folder)], check=True,
                   capture_output=True)
    name = {"single_track": "SingleTrack", "commonroad_st": "CommonRoadSt", "probe": "Probe"}.get(source.stem)
    return folder / f"{name or source.stem.replace('linearcar', 'LinearCar')}.fmu"


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("fmus")
    probe = folder / "probe.py"
    probe.write_text(PROBE)
    built = {"st": build(folder, DATA / "single_track.py"), "commonroad": build(folder, DATA / "commonroad_st.py"),
             "probe": build(folder, probe)}
    for exporter, name in (("pythonfmu", "LinearCar2"), ("pythonfmu3", "LinearCar3")):
        imports, result, time = LINEAR_CAR[exporter]
        source = folder / f"{name.lower()}.py"
        base = "Fmi3Slave" if exporter == "pythonfmu3" else "Fmi2Slave"  # its exporter finds the class by its base
        source.write_text(LINEAR_SOURCE.format(imports=imports, name=name, base=base, result=result, time=time))
        built[name] = build(folder, source, exporter)
    built["lat_accel_renamed"] = _rewrite(built["st"], folder / "NoLatAccel.fmu",
                                          lambda xml: xml.replace('name="LatAccel"', 'name="LateralAcc"'))
    return built


def _rewrite(src: Path, dest: Path, change) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = change(data.decode()).encode()
            zout.writestr(item, data)
    return dest


def _toml(table: dict) -> str:
    lines = [f"{k} = {v!r}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            lines += [f"[{k}]", *(f"{name} = {value!r}".replace("'", '"') for name, value in v.items())]
    return "\n".join(lines) + "\n"


def _map(tmp_path: Path, table: dict) -> Path:
    path = tmp_path / "plant.toml"
    path.write_text(_toml(table))
    return path


def sim_json(capsys, *argv: str) -> dict:
    assert main(["sim", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def assert_close(fmu: object, native: object, where: str = "") -> None:
    """The same structure; integers and strings equal, floats within RTOL (of the larger magnitude)."""
    if isinstance(native, dict):
        assert set(fmu) == set(native), where
        for key in native:
            assert_close(fmu[key], native[key], f"{where}.{key}")
    elif isinstance(native, list):
        assert len(fmu) == len(native), where
        for i, (a, b) in enumerate(zip(fmu, native)):
            assert_close(a, b, f"{where}[{i}]")
    elif isinstance(native, float):
        assert fmu == pytest.approx(native, rel=RTOL, abs=1e-300), where
    else:
        assert fmu == native, where


# -- canhil's single-track plant in an FMU equals --plant st ---------------------------------------------------
@pytest.mark.parametrize("law, bus, scenario", [("hinf", "loaded", "slc"), ("lqr-paper", "loaded", "dlc"),
                                                ("hinf-tracking", "ideal", "step")])
def test_the_single_track_fmu_gives_the_single_track_plants_run(fmus, capsys, law, bus, scenario):
    common = ("--law", law, "--bus", bus, "--scenario", scenario)
    native = sim_json(capsys, *common)
    fmu = sim_json(capsys, *common, "--plant", str(fmus["st"]))
    assert native["plant"] == "st" and fmu.pop("plant") == str(fmus["st"])
    native.pop("plant")
    assert fmu.pop("plant_variables") == {  # matched by name
        "inputs": {"SteerAngleCmd": "SteerAngleCmd", "VehSpeed": "VehSpeed", "RoadFriction": "RoadFriction"},
        "outputs": {"YawRate": "YawRate", "LatAccel": "LatAccel", "LatVelocity": "LatVelocity",
                    "FyfActual": "FyfActual", "SteerAngleActual": "SteerAngleActual"}}
    assert fmu["commands_applied"] > 400 and "plant_event" not in fmu
    assert_close(fmu, native)


def test_the_recorded_series_on_the_single_track_fmu_are_the_single_track_plants(fmus):
    """A recorded run takes the vehicle ECU's Python ticks, an unrecorded one the plant's run_ticks: both match."""
    on_fmu = hil.run(PythonPi(), plant=fmus["st"], scenario="dlc", bus="loaded", seed=7)
    on_st = hil.run(PythonPi(), plant="st", scenario="dlc", bus="loaded", seed=7)
    assert on_fmu.plant == str(fmus["st"]) and on_st.plant == "st"
    assert set(on_fmu.series) == set(on_st.series)
    for key, series in on_st.series.items():
        scale = max(1.0, float(np.abs(series).max()))
        np.testing.assert_allclose(on_fmu.series[key], series, rtol=0, atol=RTOL * scale, err_msg=key)
    assert_close(on_fmu.metrics["rms_yaw_error_deg_s"], on_st.metrics["rms_yaw_error_deg_s"])
    assert not any(np.isnan(s).any() for s in on_fmu.series.values())


def test_the_scenarios_friction_and_speed_reach_the_fmu(fmus, capsys):
    """RoadFriction (the FMU's parameter mu) and the imposed VehSpeed: a wet road and a slower car change the run on
    both plants alike."""
    common = ("--law", "hinf", "--bus", "ideal", "--mu", "0.6", "--duration", "3")
    native, fmu = sim_json(capsys, *common), sim_json(capsys, *common, "--plant", str(fmus["st"]))
    assert_close(fmu["rms_yaw_error_deg_s"], native["rms_yaw_error_deg_s"])
    dry = sim_json(capsys, "--law", "hinf", "--bus", "ideal", "--duration", "3", "--plant", str(fmus["st"]))
    assert dry["rms_yaw_error_deg_s"] != pytest.approx(fmu["rms_yaw_error_deg_s"], rel=1e-3)
    # A speed that changes tick by tick: the FMU's outputs are read at each step's end, so they show a new speed a
    # step later than the single-track plant's, which are algebraic in vx (a sensor sample right after a tick that
    # changed the speed reads forces at the new speed on st, at the old one on the FMU): the runs differ, slightly.
    slower = Manoeuvre("slower", "slowing lane change", 3.0, 25.0, 0.3, MANOEUVRES["slc"].segments, accel=-1.0)
    runs = [_simulate(plant, slower) for plant in ("st", str(fmus["st"]))]
    np.testing.assert_array_equal(runs[1].series["vx"], runs[0].series["vx"])
    assert runs[0].series["vx"][-1] == pytest.approx(22.0, abs=0.01)
    rms = [r.summary["rms_yaw_error_deg_s"] for r in runs]
    assert rms[1] == pytest.approx(rms[0], rel=1e-4)


def _simulate(plant: str, scenario: Manoeuvre, *, record: bool = True, mapping: Path | None = None):
    from canhil.control.law import default_controller_path, load_controller
    from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate

    vehicle = VehicleSpec(scenario=scenario, preset=get_preset("ideal"), record=record,
                          plant=parse_plant(plant, mapping))
    return simulate(vehicle, ControllerSpec(controller=load_controller(default_controller_path("hinf"))))


class PythonPi:
    period_s = 0.01

    def __init__(self) -> None:
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, t_s, inputs):
        error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
        self.integral += error * self.period_s
        return {"FyfDemand": -40_000.0 * error - 200_000.0 * self.integral}


def test_an_fmi3_plant_runs_as_the_same_model_exported_for_fmi2(fmus, capsys):
    """FMI 3.0's own calls (setFloat64, getFloat64, its doStep's results) give what FMI 2.0's give: the same Python
    model in both, so the same run to the bit."""
    common = ("--law", "hinf-tracking", "--bus", "loaded", "--scenario", "dlc", "--duration", "4")
    fmi2, fmi3 = (sim_json(capsys, *common, "--plant", str(fmus[name])) for name in ("LinearCar2", "LinearCar3"))
    assert fmi3.pop("plant").endswith("LinearCar3.fmu") and fmi2.pop("plant").endswith("LinearCar2.fmu")
    assert fmi3 == fmi2 and fmi3["commands_applied"] > 350 and "plant_event" not in fmi3


def test_an_fmi3_plant_that_asks_to_end_the_simulation_ends_the_run_there(fmus, tmp_path):
    r = hil.run(PythonPi(), plant=fmus["LinearCar3"], plant_map=_map(tmp_path, {"parameters": {"stop_after_s": 0.7}}),
                bus="ideal", duration_s=2.0)
    event = r.metrics["plant_event"]
    assert event["what"] == "the FMU stopped: the FMU asked to end the simulation at t = 0.7 s"
    assert event["t_s"] == pytest.approx(0.701) and r.metrics["duration_s"] == pytest.approx(0.71)


# -- the co-simulation, seen from inside the FMU ----------------------------------------------------------------
def test_the_fmu_gets_the_actuators_angle_at_each_steps_start_its_mean_rate_and_the_imposed_speed(fmus, tmp_path):
    """Hand-computed: a 0.1 rad step demand; the actuator's rate limit (1 rad/s) holds until the error is within
    rate x lag = 5 mrad, so for its first 95 ms the angle rises 1 mrad per ms and the mean rate is 1 rad/s."""
    plant = make_plant(parse_plant(str(fmus["probe"]), str(_map(tmp_path, PROBE_MAP))), VehicleParams(),
                       MANOEUVRES["slc"])
    try:
        plant.set_steer_command(0.1)
        plant.advance_to(0.0042)  # 4 steps of 1 ms, then one of 0.2 ms
        o = plant.outputs()
        assert o.r == pytest.approx(0.004, abs=1e-15) and o.ay == pytest.approx(1.0, abs=1e-12)  # last step's start
        assert o.fyf == pytest.approx(0.0042, abs=1e-16) and o.vy == 30.0 and o.delta == pytest.approx(0.0042)
        plant.advance_to(0.0042 + 1e-13)  # within 1e-12 s: no step of its own
        assert plant.outputs().fyf == pytest.approx(0.0042, abs=1e-16) and plant.t == 0.0042 + 1e-13
        plant.set_vx(25.0)
        plant.set_steer_command(-0.1)
        plant.advance_to(0.005)  # the interval left over is in this step: the FMU's time stays the plant's
        o = plant.outputs()
        assert o.fyf == pytest.approx(0.005, abs=1e-16) and o.vy == 25.0 and o.r == pytest.approx(0.0042)
        assert o.ay == pytest.approx(-1.0) and o.delta == pytest.approx(0.0034)  # back at the rate limit
        plant.set_steer_command(0.0)
        plant.advance_to(0.3)  # settled: the lag's exponential tail
        assert abs(plant.outputs().delta) < 1e-12 and plant.outputs().fyf == pytest.approx(0.3, abs=1e-14)
    finally:
        plant.close()


def test_with_its_own_actuator_the_fmu_gets_the_demand_and_its_own_speed_starts_at_the_scenarios(fmus, tmp_path):
    table = {"inputs": {"SteerAngleCmd": "cmd", "InitialSpeed": "speed0", "RoadFriction": "mu"},
             "outputs": {"YawRate": "o_cmd", "LatAccel": "o_rate", "FyfActual": "o_time", "LatVelocity": "o_mu",
                         "VehSpeed": "o_own_speed", "SteerAngleActual": "o_angle"},
             "parameters": {"angle": 0.0, "rate": 0.0, "speed": 0.0, "grade": 0.0}}
    scenario = MANOEUVRES["slc"].replace(vx=27.0, mu=0.45)
    plant = make_plant(parse_plant(str(fmus["probe"]), str(_map(tmp_path, table))), scenario.params_for(
        VehicleParams()), scenario)
    try:
        assert not plant.imposed_speed and plant.vx == 27.0 and plant.outputs().vy == 0.45
        plant.set_steer_command(0.5)  # beyond canhil's 0.35 rad clip: an own actuator gets it as it is
        plant.advance_to(0.002)
        assert plant.outputs().r == 0.5
        with pytest.raises(InputError, match="its speed is its own"):
            plant.set_vx(20.0)
    finally:
        plant.close()
    del table["inputs"]["InitialSpeed"]  # then it starts at its own 20 m/s, not the scenario's
    table["parameters"]["speed0"] = 20.0
    with pytest.raises(FmuError, match="it starts at 20 m/s, the scenario at 27 m/s: give it a parameter "
                                       "InitialSpeed"):
        make_plant(parse_plant(str(fmus["probe"]), str(_map(tmp_path, table))), VehicleParams(), scenario)


# -- the library's model in an FMU equals the same model integrated here ---------------------------------------
def test_the_commonroad_fmu_equals_the_library_model_integrated_natively(fmus):
    """The FMU against vehicle_dynamics_st integrated here the same way: RK4 in two substeps over each step the
    vehicle ECU would take (1 ms, shortened at a command instant), the actuator's mean rate held as u1.

    Tolerance: none. Both run the library's own Python on the same doubles in the same order (the FMU's code is
    Python run by pythonfmu in this interpreter, and fmpy passes doubles through unchanged), so they agree to the
    bit; any other difference would be the co-simulation's (a step, a held input, a rounding of an input)."""
    from canhil._core import actuator_step
    from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
    from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

    p = parameters_vehicle2()
    f = lambda x, u: vehicle_dynamics_st(x, u, p)  # noqa: E731
    params = VehicleParams()
    scenario = MANOEUVRES["slc"]
    plant = make_plant(parse_plant(str(fmus["commonroad"])), params, scenario)
    commands = [(0.0, 0.02), (0.2346, -0.03), (0.5001, 0.01), (0.7777, 0.0), (1.2, 0.0)]  # (t, road-wheel demand)
    x, delta, t = [0.0, 0.0, 0.0, 30.0, 0.0, 0.0, 0.0], 0.0, 0.0
    seen = []

    def step(h: float, demand: float) -> None:
        nonlocal x, delta, t
        after = actuator_step(delta, demand, h, params.steer_lag, params.steer_rate_max)
        u = [(after - delta) / h, 0.0]
        for _ in range(2):
            x = _rk4(f, x, u, h / 2)
        delta, t = after, t + h

    try:
        assert not plant.imposed_speed and plant.vx == 30.0
        for (_, demand), (end, _) in zip(commands, commands[1:]):
            plant.set_steer_command(demand)
            while end - t > 0.001 + 1e-12:  # the plant's steps to an instant: 1 ms, the last one shortened
                step(0.001, demand)
            if end - t > 1e-12:
                step(end - t, demand)
            plant.advance_to(end)
            o = plant.outputs()
            beta, v = x[6], x[3]
            assert (o.r, o.vy, o.vx, o.delta) == (x[5], v * math.sin(beta), v * math.cos(beta), x[2]), end
            seen.append(abs(o.r))
        assert max(seen) > 0.05  # it turned
    finally:
        plant.close()


def _rk4(f, x, u, h):
    k1 = f(x, u)
    k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)], u)
    k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)], u)
    k4 = f([a + h * b for a, b in zip(x, k3)], u)
    return [a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]


def test_a_controller_closes_the_loop_on_the_commonroad_fmu(fmus):
    r = hil.run(PythonPi(), plant=str(fmus["commonroad"]), scenario="slc", bus="loaded")
    assert r.plant == str(fmus["commonroad"]) and r.metrics["plant"] == str(fmus["commonroad"])
    assert r.verdict["loop_closed"].passed and r.metrics["commands_applied"] > 500 and "plant_event" not in r.metrics
    assert 0.0 < np.ptp(r.series["vx"]) < 0.5  # its own speed: the lane change's slip angle takes some of it


# -- bad input ---------------------------------------------------------------------------------------------------
def one_line_error(capsys, *argv: str) -> str:
    assert main(["sim", "--duration", "0.5", *argv]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("canhil sim: error:"), err
    return err


def test_what_is_not_a_usable_plant_fmu_is_a_one_line_error(fmus, capsys, tmp_path):
    assert "cannot read FMU" in one_line_error(capsys, "--plant", str(tmp_path / "missing.fmu"))
    (tmp_path / "text.fmu").write_text("a text file")
    assert "text.fmu: not an FMU (BadZipFile" in one_line_error(capsys, "--plant", str(tmp_path / "text.fmu"))
    me = _rewrite(fmus["st"], tmp_path / "me.fmu", lambda xml: xml.replace("<CoSimulation", "<ModelExchange"))
    assert "me.fmu: a model-exchange FMU; canhil runs co-simulation FMUs" in one_line_error(capsys, "--plant", str(me))
    fixed = _rewrite(fmus["st"], tmp_path / "fixed.fmu", lambda xml: xml.replace(
        'canHandleVariableCommunicationStepSize="true"', 'canHandleVariableCommunicationStepSize="false"'))
    assert "fixed.fmu: it cannot take communication steps of varying length" in one_line_error(
        capsys, "--plant", str(fixed))
    assert ("NoLatAccel.fmu: no output for LatAccel: name an FMU output LatAccel or map one in the mapping file's "
            "[outputs] (its outputs: FyfActual, LatVelocity, LateralAcc, SteerAngleActual, YawRate)") in one_line_error(
        capsys, "--plant", str(fmus["lat_accel_renamed"]))
    with pytest.raises(FileAccessError, match="cannot read FMU .*missing.fmu: not found"):
        hil.run(PythonPi(), plant=tmp_path / "missing.fmu")


@pytest.mark.parametrize("table, says", [
    ({"outputs": {"YawRate": "psi_dot"}},
     "mapping [outputs] maps YawRate to 'psi_dot', which is not an output of the FMU (its outputs: FyfActual, "),
    ({"inputs": {"Throttle": "SteerAngleCmd"}}, "mapping [inputs] names 'Throttle', not a plant input (those are: "),
    ({"inputs": {"RoadFriction": "YawRate"}}, "maps RoadFriction to 'YawRate', which is not a parameter of the FMU"),
    ({"parameters": {"RoadFriction": 0.3}},
     "mapping [parameters] sets 'RoadFriction', which canhil sets to the scenario's RoadFriction"),
])
def test_a_mapping_file_naming_an_unknown_variable_or_role_is_a_one_line_error(fmus, capsys, tmp_path, table, says):
    assert says in one_line_error(capsys, "--plant", str(fmus["st"]), "--plant-map", str(_map(tmp_path, table)))


def test_a_mapping_file_that_is_not_one_or_is_given_without_an_fmu_is_a_one_line_error(fmus, capsys, tmp_path):
    path = _map(tmp_path, {"step_s": 0.001})
    assert "plant.toml: unknown key 'step_s' (known: inputs, outputs, parameters)" in one_line_error(
        capsys, "--plant", str(fmus["st"]), "--plant-map", str(path))
    path.write_text("[outputs]\nYawRate = 3\n")
    assert "plant.toml: [outputs] YawRate must be an FMU variable name" in one_line_error(
        capsys, "--plant", str(fmus["st"]), "--plant-map", str(path))
    assert "a plant mapping file is for an FMU plant (FILE.fmu), not for 'mb'" in one_line_error(
        capsys, "--plant", "mb", "--plant-map", str(path))
    assert "FMU mapping file " in one_line_error(capsys, "--plant", str(fmus["st"]), "--plant-map",
                                                            str(tmp_path / "none.toml"))


@pytest.mark.parametrize("change, says", [
    (lambda t: t["inputs"].pop("SteerAngleActual") and t["inputs"].pop("SteerRate") and t["parameters"].update(
        angle=0.0, rate=0.0), "no steering input: name an FMU input SteerAngleActual or SteerRate"),
    (lambda t: t["inputs"].update(SteerAngleCmd="cmd") or t["parameters"].pop("cmd"),
     "it takes SteerAngleCmd (its own actuator) and SteerAngleActual (canhil's actuator's): give it one of the two"),
    (lambda t: t["outputs"].update(VehSpeed="o_own_speed"), "VehSpeed is both an input and an output"),
    (lambda t: t["inputs"].pop("VehSpeed") and t["parameters"].update(speed=0.0),
     "VehSpeed is neither an input nor an output"),
    (lambda t: t["parameters"].pop("grade"), "FMU input 'grade' has no source: name it after a plant input"),
])
def test_an_fmu_that_does_not_fit_the_plants_roles_is_refused_naming_why(fmus, tmp_path, change, says):
    table = json.loads(json.dumps(PROBE_MAP))
    change(table)
    with pytest.raises(FmuError, match=re.escape(says)):
        make_plant(parse_plant(str(fmus["probe"]), str(_map(tmp_path, table))), VehicleParams(), MANOEUVRES["slc"])


def test_an_fmu_with_its_own_speed_cannot_follow_a_scenarios_acceleration(fmus):
    faster = MANOEUVRES["slc"].replace(accel=0.5)
    with pytest.raises(FmuError, match=re.escape("CommonRoadSt.fmu: its speed is its own (output VehSpeed), so it "
                                                 "cannot follow the acceleration of scenario slc (0.5 m/s²)")):
        make_plant(parse_plant(str(fmus["commonroad"])), VehicleParams(), faster)


@pytest.mark.parametrize("parameter, at, says", [
    ("fail_after_s", 1.0, "the FMU stopped: doStep at t = 1 s failed (fmi2DoStep failed with status 2 (discard).)"),
    ("nan_after_s", 0.5, "the FMU gave nan for YawRate (variable 'YawRate')"),
])
def test_an_fmu_that_fails_or_gives_nan_mid_run_ends_the_run_with_the_event_and_no_nan(fmus, tmp_path, capsys,
                                                                                       parameter, at, says):
    mapping = _map(tmp_path, {"parameters": {parameter: at}})
    r = hil.run(PythonPi(), plant=fmus["st"], plant_map=mapping, bus="ideal", duration_s=3.0)
    event = r.metrics["plant_event"]
    assert event["what"] == says
    assert at < event["t_s"] <= at + 0.001 + 1e-9  # the end of the step that was not taken
    assert r.metrics["duration_s"] == pytest.approx(event["t_s"], abs=0.0101)  # ended at the next sensor sample
    assert r.series["t"][-1] < at + 0.02 and not any(np.isnan(s).any() for s in r.series.values())
    assert main(["sim", "--plant", str(fmus["st"]), "--plant-map", str(mapping), "--bus", "ideal", "--duration",
                 "3"]) == 0
    out = capsys.readouterr().out
    assert f"the plant left its valid range at t = {event['t_s']:.4f} s: {says}" in out and "the run ended there" in out


def test_a_plant_fmu_whose_first_outputs_are_not_finite_is_refused(fmus, tmp_path):
    mapping = _map(tmp_path, {"parameters": {"m": math.inf}})  # an infinite mass: its first forces are inf x 0
    with pytest.raises(FmuError, match=r"SingleTrack.fmu: after its initialisation it gives nan for LatAccel"):
        make_plant(parse_plant(str(fmus["st"]), str(mapping)), VehicleParams(), MANOEUVRES["slc"])


# -- every command that takes --plant ---------------------------------------------------------------------------
def test_canhil_run_hands_the_fmu_and_its_mapping_to_its_vehicle_process(tmp_path):
    from canhil.cli import build_parser
    from canhil.cli.run import _passthrough

    args = build_parser("run").parse_args(["run", "--interface", "socketcan", "--channel", "vcan0", "--plant",
                                           "car.fmu", "--plant-map", "car.toml"])
    vehicle, controller = _passthrough(args)
    assert vehicle[vehicle.index("--plant") + 1] == "car.fmu"
    assert vehicle[vehicle.index("--plant-map") + 1] == "car.toml" and "--plant-map" not in controller


def test_codesign_runs_its_manoeuvres_on_the_fmu_plant(fmus):
    from canhil.codesign.flow import codesign
    from canhil.codesign.network import Network

    net = Network.load(default_dbc_path(), get_preset("ideal"))
    on_fmu = codesign(net, law="lqr", manoeuvres=("step",), duration_s=1.5, plant=parse_plant(str(fmus["st"])))
    on_st = codesign(net, law="lqr", manoeuvres=("step",), duration_s=1.5)
    assert on_fmu.to_dict()["plant"] == str(fmus["st"])
    assert_close(on_fmu.runs[0].metrics["rms_yaw_error_deg_s"], on_st.runs[0].metrics["rms_yaw_error_deg_s"])


def test_the_paper_and_a_study_refuse_an_fmu_plant_saying_why(fmus, capsys, tmp_path):
    assert main(["paper", "--quick", "--plant", str(fmus["st"]), "--out", str(tmp_path / "paper")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "real-loop margin, a linearisation of the plant's state, which an FMU does " \
        "not expose" in err and not (tmp_path / "paper").exists()
    from canhil.study import space

    with pytest.raises(InputError, match=r"parameter 'plant': '.*SingleTrack.fmu' must be st, mb or mb:.*an FMU plant "
                                         r"is not a study parameter"):
        space.parse_range(f"plant=st,{fmus['st']}")


def test_the_fmu_plant_runs_on_the_wall_clock(fmus):
    r = hil.run_realtime(PythonPi(), plant=fmus["st"], bus="ideal", duration_s=1.0, max_lateness_s=1.0)
    assert r.plant == str(fmus["st"]) and r.metrics["plant"] == str(fmus["st"]) and r.metrics["mode"] == "real-time"
    assert r.metrics["commands_applied"] > 30 and "plant_event" not in r.metrics


def test_a_users_script_outside_the_repository_runs_a_controller_on_an_fmu_plant(fmus, tmp_path):
    (tmp_path / "car.fmu").write_bytes(fmus["st"].read_bytes())
    script = textwrap.dedent('''
        import canhil.hil as hil


        class Pi:
            period_s = 0.01

            def __init__(self):
                self.integral = 0.0

            def step(self, t_s, inputs):
                error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
                self.integral += error * self.period_s
                return {"FyfDemand": -40000.0 * error - 200000.0 * self.integral}


        on_fmu = hil.run(Pi(), plant="car.fmu", duration_s=2.0)
        on_st = hil.run(Pi(), duration_s=2.0)
        on_mb = hil.run(Pi(), plant="mb", duration_s=2.0)
        assert (on_fmu.plant, on_st.plant, on_mb.plant) == ("car.fmu", "st", "mb:paper")
        assert abs(on_fmu.metrics["rms_yaw_error_deg_s"] / on_st.metrics["rms_yaw_error_deg_s"] - 1) < 1e-9
        assert on_mb.metrics["rms_yaw_error_deg_s"] != on_st.metrics["rms_yaw_error_deg_s"]
        print("plant", on_fmu.plant, on_fmu.passed)
    ''')
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "plant car.fmu True" in done.stdout


def test_a_plant_that_is_not_a_name_or_path_or_a_mapping_without_an_fmu_is_refused():
    with pytest.raises(InputError, match="plant must be st, mb, mb:SET or the path of an FMU, got 3"):
        hil.run(PythonPi(), plant=3)
    with pytest.raises(InputError, match="a plant mapping file is for an FMU plant"):
        hil.run(PythonPi(), plant="mb", plant_map="car.toml")


def test_canhil_hil_judges_a_commonroad_car_against_that_cars_floor_as_the_paper_does():
    from canhil.paper.floor import tracking_floor
    from canhil.vehicle.mb_params import mb_params

    man = MANOEUVRES["slc"]
    bmw = hil.run(PythonPi(), plant="mb:bmw-320i", bus="ideal", duration_s=1.0)
    paper_car = hil.run(PythonPi(), plant="mb", bus="ideal", duration_s=1.0)
    base = VehicleParams()
    car = mb_params("bmw-320i", man.params_for(base)).single_track(base)  # canhil paper's floor of that car
    assert bmw.plant == "mb:bmw-320i" and bmw.floor.rms_yaw_error_deg_s == pytest.approx(
        tracking_floor(man, car).rms_deg_s, rel=1e-9)
    assert paper_car.floor == hil.run(PythonPi(), bus="ideal", duration_s=1.0).floor != bmw.floor
