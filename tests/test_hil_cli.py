"""The command line's side of a controller under test: --controller-py, --junit, --u-max, and their errors.

The JUnit reports are read back with junitparser (an independent reader of the format CI systems take).
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest
from junitparser import Failure, JUnitXml, Skipped

from canhil.cli import main

CONTROLLER = textwrap.dedent('''
    import canhil.hil as hil


    class Pi:
        period_s = 0.01

        def __init__(self):
            self.integral = 0.0

        def step(self, t_s, inputs):
            error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
            self.integral += error * self.period_s
            return {"FyfDemand": -40000.0 * error - 200000.0 * self.integral}


    def make_pi():
        return Pi()


    class Crashes(Pi):
        def step(self, t_s, inputs):
            return {"FyfDemand": inputs["NoSuchSignal"]}


    class BrokenInit:
        def __init__(self):
            raise RuntimeError("no calibration file")
''')


def line_of(text: str) -> int:
    return next(n for n, line in enumerate(CONTROLLER.splitlines(), 1) if text in line)


@pytest.fixture
def ctl(tmp_path: Path) -> Path:
    path = tmp_path / "my_controller.py"
    path.write_text(CONTROLLER)
    return path


def run_json(argv: list[str], capsys) -> tuple[int, dict, str]:
    code = main([*argv, "--json"])
    out = capsys.readouterr()
    return code, json.loads(out.out) if out.out else {}, out.err


@pytest.mark.parametrize("name", ["Pi", "make_pi"])
def test_sim_runs_a_class_or_a_factory_from_a_file(ctl, capsys, name):
    code, s, _ = run_json(["sim", "--bus", "ideal", "--duration", "2", "--controller-py", f"{ctl}:{name}"], capsys)
    assert code == 0
    assert s["controller"]["dut"]["name"] == f"my_controller.py:{name}" and s["law"] is None
    assert s["commands_applied"] > 190 and s["u_max_n"] == 1125.0 and s["tau_max_s"] is None


def test_the_text_summary_names_the_controller_and_its_faults(ctl, capsys):
    assert main(["sim", "--bus", "ideal", "--duration", "1", "--controller-py", f"{ctl}:Crashes"]) == 0
    out, err = capsys.readouterr()
    assert "controller my_controller.py:Crashes, period 10 ms, u_max 1125 N (the vehicle's: it has no u_max)" in out
    assert "controller fault exception: 99 times, first at 0.011 s: step() raised KeyError: 'NoSuchSignal' " \
           f"(my_controller.py, line {line_of('NoSuchSignal')}, in step)" in out
    assert f'File "{ctl}", line {line_of("NoSuchSignal")}, in step' in err and "canhil/ecu" not in err


def test_sim_junit_has_one_case_per_check_and_exits_3_when_one_fails(ctl, tmp_path, capsys):
    report = tmp_path / "hil.xml"
    code, s, _ = run_json(["sim", "--bus", "loaded", "--controller-py", f"{ctl}:Pi", "--junit", str(report),
                           "--tracking-factor", "1.2"], capsys)
    assert code == 3  # the PI tracks at 1.67 x the floor, above the 1.2 asked for
    suites = list(JUnitXml.fromfile(str(report)))
    assert [s.name for s in suites] == ["canhil sim slc loaded"]
    cases = {c.name: c for c in suites[0]}
    assert list(cases) == [c["name"] for c in s["verdict"]["checks"]]
    assert suites[0].tests == 7 and suites[0].failures == 1 and suites[0].skipped == 0
    failure = cases["tracking"].result[0]
    assert isinstance(failure, Failure) and "x the floor" in failure.message and "limit 1.2 x" in failure.message
    assert all(not c.result for name, c in cases.items() if name != "tracking")
    props = {p.name: p.value for p in suites[0].properties()}
    assert props["controller"] == "my_controller.py:Pi" and props["bus"] == "loaded"
    assert float(props["rms_yaw_error_deg_s"]) == s["rms_yaw_error_deg_s"]


def test_sim_junit_of_a_packaged_law_that_rings(tmp_path, capsys):
    report = tmp_path / "hil.xml"
    code, s, _ = run_json(["sim", "--law", "lqr-paper", "--bus", "loaded", "--junit", str(report)], capsys)
    assert code == 3
    cases = {c.name: c for c in next(iter(JUnitXml.fromfile(str(report))))}
    assert isinstance(cases["no_oscillation"].result[0], Failure)
    assert isinstance(cases["tracking"].result[0], Skipped)


def test_a_packaged_run_without_junit_is_unchanged_by_the_verdict(capsys):
    code, s, _ = run_json(["sim", "--bus", "ideal", "--duration", "1"], capsys)
    assert code == 0 and "verdict" not in s and "dut" not in s["controller"]


@pytest.mark.slow
def test_the_vehicle_alone_judges_what_it_can_and_says_what_it_cannot(tmp_path, capsys):
    report = tmp_path / "vehicle.xml"
    code, s, _ = run_json(["vehicle", "--interface", "virtual", "--channel", "canhil-test-vehicle-junit", "--bus",
                           "ideal", "--duration", "0.3", "--max-lateness", "1", "--junit", str(report)], capsys)
    assert code == 3  # no controller on the channel: the loop never closed
    cases = {c.name: c for c in next(iter(JUnitXml.fromfile(str(report))))}
    assert isinstance(cases["loop_closed"].result[0], Failure)
    for name, says in (("limits_respected", "does not know the controller's u_max (canhil vehicle --u-max N)"),
                       ("no_faults", "the vehicle does not see the controller's own faults"),
                       ("loop_delay_bound", "no command took effect")):
        assert isinstance(cases[name].result[0], Skipped) and says in cases[name].result[0].message
    code, s, _ = run_json(["vehicle", "--interface", "virtual", "--channel", "canhil-test-vehicle-junit", "--bus",
                           "ideal", "--duration", "0.3", "--max-lateness", "1", "--u-max", "900", "--junit",
                           str(report)], capsys)
    cases = {c.name: c for c in next(iter(JUnitXml.fromfile(str(report))))}
    assert s["u_max_n"] == 900.0 and s["commands_over_limit"] == 0 and not cases["limits_respected"].result


def test_the_controller_ecu_runs_a_controller_object_in_real_time(ctl, capsys):
    code, s, _ = run_json(["controller", "--interface", "virtual", "--channel", "canhil-test-ctl-py", "--duration",
                           "0.2", "--controller-py", f"{ctl}:Pi"], capsys)
    assert code == 0 and s["dut"]["name"] == "my_controller.py:Pi" and s["status"] == "INIT"  # no vehicle: no data
    assert s["lateness_s"]["bound_s"] is None  # a controller object's slowness is its overrun, not a lateness error


@pytest.mark.parametrize("argv, says", [
    (["--controller-py", "{dir}/nope.py:Pi"], "cannot read controller file {dir}/nope.py: not found"),
    (["--controller-py", "{ctl}"], "give it as FILE.py:NAME"),
    (["--controller-py", "{ctl}:Nothing"], "my_controller.py: defines no class or factory 'Nothing' (it defines: "
                                           "BrokenInit, Crashes, Pi, make_pi)"),
    (["--controller-py", "{ctl}:BrokenInit"], "my_controller.py:BrokenInit() raised RuntimeError: no calibration "
                                              f"file (my_controller.py, line {line_of('calibration')}, in __init__)"),
    (["--controller-py", "{ctl}:Pi", "--period", "0.02"], "runs at its own period_s (0.01 s), not 0.02 s"),
    (["--controller-py", "{ctl}:Pi", "--fmu-map", "{ctl}"], "--fmu-map maps the variables of an FMU"),
    (["--fmu-map", "{ctl}"], "--fmu-map maps the variables of --controller FILE.fmu: give the FMU too"),
])
def test_bad_controller_options_are_one_line_errors(ctl, capsys, argv, says):
    argv = [a.format(ctl=ctl, dir=ctl.parent) for a in argv]
    assert main(["sim", "--duration", "0.1", *argv]) == 1
    last = capsys.readouterr().err.splitlines()[-1]  # after the user's own traceback, if their code raised
    assert last.startswith("canhil sim: error: ") and says.format(dir=ctl.parent) in last


@pytest.mark.parametrize("argv, says", [
    (["--controller-py", "x.py:Pi", "--law", "hinf"], "argument --law: not allowed with argument --controller-py"),
    (["--tracking-factor", "0.5"], "argument --tracking-factor: must be from 1 to 1e+06: '0.5'"),
])
def test_bad_option_combinations_are_usage_errors(capsys, argv, says):
    with pytest.raises(SystemExit) as info:
        main(["sim", *argv])
    assert info.value.code == 2 and says in capsys.readouterr().err


def test_an_import_error_in_the_controller_file_shows_the_users_traceback(tmp_path, capsys):
    bad = tmp_path / "typo.py"
    bad.write_text("import math\n\nclass Pi:\n    period_s = math.tau / 0\n")
    assert main(["sim", "--controller-py", f"{bad}:Pi"]) == 1
    err = capsys.readouterr().err
    assert "canhil sim: error: " + str(bad) + ": importing it raised ZeroDivisionError: float division by zero " \
           "(typo.py, line 4, in Pi)" in err
    assert 'File "' + str(bad) + '", line 4, in Pi' in err


def test_the_vehicle_does_not_take_an_fmu_nor_the_controller_its_u_max(capsys, tmp_path):
    assert main(["vehicle", "--interface", "virtual", "--channel", "x", "--controller", str(tmp_path / "c.fmu")]) == 1
    assert "the vehicle ECU does not run an FMU; give it the FMU's front-force limit with --u-max N" in \
        capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["controller", "--interface", "virtual", "--channel", "x", "--u-max", "10"])
