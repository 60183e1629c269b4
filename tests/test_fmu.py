"""FMU controllers: FMUs made here by third-party exporters (pythonfmu for FMI 2.0, pythonfmu3 for FMI 3.0) from a
small PI law, run by canhil's FMU adapter (fmpy) in the loop, against the same PI law as a Python object.

The FMU computes its reference itself (eq. (50), l = 2.7 m, kus = 0.002, as the DBC's comments give it), so
nothing of canhil is inside it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import canhil.hil as hil
from canhil.cli import main
from canhil.errors import FileAccessError, FmuError, ParseError
from canhil.fmu import Fmu

KP, KI = -40_000.0, -200_000.0

PI_FMI2 = f'''
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class {{name}}(Fmi2Slave):
    description = "PI yaw-rate controller"
    default_experiment = DefaultExperiment(step_size={{step}})

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.{{r}} = self.{{delta}} = self.VehSpeed = self.{{u}} = self.integral = 0.0
        self.kp, self.ki = {KP!r}, {KI!r}
        for var in ("{{r}}", "{{delta}}", "VehSpeed"):
            self.register_variable(Real(var, causality=Fmi2Causality.input))
        self.register_variable(Real("{{u}}", causality=Fmi2Causality.output))
        for var in ("kp", "ki"):
            self.register_variable(Real(var, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        {{extra}}

    def do_step(self, current_time, step_size):
        vx = max(self.VehSpeed, 1.0)
        error = self.{{r}} - vx * self.{{delta}} / (2.7 * (1.0 + 0.002 * vx * vx))
        self.integral += error * step_size
        self.{{u}} = self.kp * error + self.ki * self.integral
        return current_time < {{fail_after}}
'''

PI_FMI3 = f'''
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64


class Pi3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = self.r = self.delta = self.VehSpeed = self.u = self.integral = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        for var in ("r", "delta", "VehSpeed"):
            self.register_variable(Float64(var, causality=Fmi3Causality.input))
        self.register_variable(Float64("u", causality=Fmi3Causality.output))

    def do_step(self, current_time, step_size):
        vx = max(self.VehSpeed, 1.0)
        error = self.r - vx * self.delta / (2.7 * (1.0 + 0.002 * vx * vx))
        self.integral += error * step_size
        self.u = {KP!r} * error + {KI!r} * self.integral
        return True
'''


def build(folder: Path, exporter: str, source: str, name: str) -> Path:
    script = folder / f"{name.lower()}.py"
    script.write_text(source)
    subprocess.run([sys.executable, "-m", exporter, "build", "-f", str(script), "-d", str(folder)], check=True,
                   capture_output=True)
    return folder / f"{name}.fmu"


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("fmus")
    fmi2 = dict(r="YawRate", delta="SteerWheelReq", u="FyfDemand", extra="", fail_after="1e9", step="None")
    return {
        "by_name": build(folder, "pythonfmu", PI_FMI2.format(name="PiByName", **{**fmi2, "step": "0.01"}),
                         "PiByName"),
        "mapped": build(folder, "pythonfmu", PI_FMI2.format(name="PiMapped", **{**fmi2, "r": "r", "delta": "d",
                                                                              "u": "u"}), "PiMapped"),
        "failing": build(folder, "pythonfmu", PI_FMI2.format(name="PiFailing", **{**fmi2, "fail_after": "1.0"}),
                         "PiFailing"),
        "foreign_input": build(folder, "pythonfmu", PI_FMI2.format(name="PiForeign", **{
            **fmi2, "extra": 'self.Brake = 0.0; self.register_variable(Real("Brake", causality=Fmi2Causality.input))'
        }), "PiForeign"),
        "fmi3": build(folder, "pythonfmu3", PI_FMI3, "Pi3"),
    }


class PythonPi:
    period_s = 0.01

    def __init__(self) -> None:
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, t_s, inputs):
        error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
        self.integral += error * self.period_s
        return {"FyfDemand": KP * error + KI * self.integral}


FIGURES = ("rms_yaw_error_deg_s", "peak_yaw_error_deg_s", "max_abs_fyf_n", "max_abs_fyf_demand_n", "commands_applied",
           "saturated_fraction")


@pytest.fixture(scope="module")
def python_pi() -> dict:
    return hil.run(PythonPi(), bus="loaded").metrics


@pytest.mark.parametrize("which, mapping", [
    ("by_name", None),
    ("mapped", {"period_s": 0.01, "inputs": {"YawRate": "r", "SteerWheelReq": "d"}, "outputs": {"FyfDemand": "u"}}),
    ("fmi3", {"period_s": 0.01, "inputs": {"YawRate": "r", "SteerWheelReq": "delta"},
              "outputs": {"FyfDemand": "u"}}),
])
def test_an_fmu_pi_gives_the_figures_of_the_same_pi_in_python(fmus, python_pi, which, mapping, tmp_path):
    if mapping is not None:  # as a file, the way the command line takes it
        path = tmp_path / "map.toml"
        path.write_text(_toml(mapping))
        mapping = path
    controller = hil.FmuController(fmus[which], mapping)
    try:
        metrics = hil.run(controller, bus="loaded").metrics
    finally:
        controller.close()
    for key in FIGURES:
        assert metrics[key] == pytest.approx(python_pi[key], rel=1e-6, abs=1e-9), key
    assert metrics["controller"]["dut"]["name"] == fmus[which].name


def test_an_fmu_runs_from_the_command_line_and_twice_the_same(fmus, python_pi, capsys, tmp_path):
    mapping = tmp_path / "map.toml"
    mapping.write_text('period_s = 0.01\nu_max = 1125.0\n[parameters]\nkp = -40000.0\n')
    runs = []
    for _ in range(2):
        assert main(["sim", "--controller", str(fmus["by_name"]), "--fmu-map", str(mapping), "--json"]) == 0
        runs.append(json.loads(capsys.readouterr().out))
    assert runs[0]["rms_yaw_error_deg_s"] == runs[1]["rms_yaw_error_deg_s"]
    assert runs[0]["rms_yaw_error_deg_s"] == pytest.approx(python_pi["rms_yaw_error_deg_s"], rel=1e-6)
    assert runs[0]["controller"]["dut"]["u_max_source"] == "controller"


def test_a_parameter_of_the_mapping_file_reaches_the_fmu(fmus, python_pi, tmp_path):
    mapping = tmp_path / "map.toml"
    mapping.write_text("period_s = 0.01\n[parameters]\nkp = -20000.0\n")
    controller = hil.FmuController(fmus["by_name"], mapping)
    try:
        softer = hil.run(controller, bus="loaded", duration_s=3.0).metrics
    finally:
        controller.close()
    assert softer["rms_yaw_error_deg_s"] != pytest.approx(python_pi["rms_yaw_error_deg_s"], rel=1e-3)


def test_an_fmu_whose_step_fails_is_a_controller_fault_and_the_vehicle_falls_back(fmus):
    r = hil.run(hil.FmuController(fmus["failing"], {"period_s": 0.01}), bus="ideal", duration_s=2.0)
    fault = r.faults["exception"]
    assert "FmuError" in fault.message and "doStep at t = 1" in fault.message and "failed" in fault.message
    assert fault.first_s == pytest.approx(1.0, abs=0.02)
    assert r.metrics["fallback_events"]["vehicle"] == 1


def test_an_fmu_path_is_a_controller_too(fmus):
    r = hil.run(str(fmus["by_name"]), bus="ideal", duration_s=0.5)  # its period: the FMU's default step size
    assert r.metrics["controller"]["dut"]["period_s"] == 0.01 and r.metrics["commands_applied"] > 40
    with pytest.raises(FmuError, match="PiMapped.fmu: the FMU gives no default step size: give period_s"):
        hil.FmuController(fmus["mapped"], {"inputs": {"YawRate": "r", "SteerWheelReq": "d"},
                                           "outputs": {"FyfDemand": "u"}})


def test_the_adapter_opens_steps_resets_and_closes(fmus):
    with Fmu(fmus["by_name"], start_values={"kp": -1.0}) as fmu:
        assert fmu.fmi_version == "2.0"
        assert set(fmu.names("input")) == {"YawRate", "SteerWheelReq", "VehSpeed"}
        assert fmu.names("output") == ("FyfDemand",)
        ins, out = fmu.references(["YawRate", "SteerWheelReq", "VehSpeed"]), fmu.references(["FyfDemand"])
        fmu.set_reals(ins, [0.1, 0.0, 30.0])
        fmu.do_step(0.0, 0.01)
        first = fmu.get_reals(out)[0]
        assert first == pytest.approx(-1.0 * 0.1 + KI * 0.1 * 0.01)
        fmu.reset()  # a fresh instance: the integral is gone, the start value kept
        fmu.set_reals(ins, [0.1, 0.0, 30.0])
        fmu.do_step(0.0, 0.01)
        assert fmu.get_reals(out)[0] == first
    assert not Path(fmu._dir).exists()


def _toml(table: dict) -> str:
    lines = [f"{k} = {v!r}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            lines += [f"[{k}]", *(f'{name} = "{var}"' for name, var in v.items())]
    return "\n".join(lines) + "\n"


def _rewrite(src: Path, dest: Path, change) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = change(data.decode()).encode()
            zout.writestr(item, data)
    return dest


def test_what_is_not_a_usable_fmu_is_a_one_line_error(fmus, tmp_path):
    with pytest.raises(FileAccessError, match="cannot read FMU .*missing.fmu: not found"):
        Fmu(tmp_path / "missing.fmu")
    (tmp_path / "text.fmu").write_text("hello")
    with pytest.raises(FmuError, match=r"text.fmu: not an FMU \(BadZipFile"):
        Fmu(tmp_path / "text.fmu")
    with zipfile.ZipFile(tmp_path / "empty.fmu", "w") as z:
        z.writestr("readme.txt", "no model description")
    with pytest.raises(FmuError, match=r"empty.fmu: not an FMU \(KeyError"):
        Fmu(tmp_path / "empty.fmu")
    me = _rewrite(fmus["by_name"], tmp_path / "me.fmu", lambda xml: xml.replace("<CoSimulation", "<ModelExchange"))
    with pytest.raises(FmuError, match="me.fmu: a model-exchange FMU; canhil runs co-simulation FMUs"):
        Fmu(me)
    with pytest.raises(FmuError, match=r"no variable 'gain' \(it has: .*kp"):
        Fmu(fmus["by_name"], start_values={"gain": 1.0})


@pytest.mark.parametrize("which, mapping, says", [
    ("foreign_input", None, "FMU input 'Brake' has no source: name it after a signal"),
    ("mapped", {"period_s": 0.01}, "FMU input 'r' has no source"),
    ("mapped", {"period_s": 0.01, "inputs": {"YawRate": "r", "SteerWheelReq": "d"}},
     "no output for FyfDemand: name an FMU output FyfDemand or map one"),
    ("by_name", {"period_s": 0.01, "outputs": {"FyfDemand": "v"}}, "maps FyfDemand to 'v', which is not an output"),
    ("by_name", {"period_s": 0.01, "outputs": {"CtrlStatus": "FyfDemand"}}, "mapping \\[outputs\\] names 'CtrlStatus'"),
    ("by_name", {"period_s": 0.01, "inputs": {"YawRat": "YawRate"}}, "names 'YawRat', not a signal a controller gets"),
])
def test_an_fmu_that_does_not_fit_the_dbc_is_refused_naming_the_variable(fmus, which, mapping, says):
    with pytest.raises(FmuError, match=says):
        hil.FmuController(fmus[which], mapping)


def test_a_bad_mapping_file_names_the_file_and_the_key(fmus, tmp_path):
    path = tmp_path / "map.toml"
    path.write_text("period = 0.01\n")
    with pytest.raises(ParseError, match=r"map.toml: unknown key 'period' \(known: period_s"):
        hil.FmuController(fmus["by_name"], path)
    path.write_text("[inputs]\nYawRate = 3\n")
    with pytest.raises(ParseError, match=r"map.toml: \[inputs\] YawRate must be an FMU variable name"):
        hil.FmuController(fmus["by_name"], path)
    path.write_text("period_s = -1\n")
    with pytest.raises(ParseError, match="period_s must be a positive number"):
        hil.FmuController(fmus["by_name"], path)
