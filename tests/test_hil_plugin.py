"""The pytest plugin, as a user meets it: an empty folder outside this repository with only their test file,
and ``python -m pytest`` run there (the plugin is found through its ``pytest11`` entry point, as after a plain
``pip install canhil``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from junitparser import JUnitXml

USER_TEST = textwrap.dedent('''
    import pytest

    import canhil.hil as hil


    class Pi:
        period_s = 0.01

        def __init__(self):
            self.integral = 0.0

        def step(self, t_s, inputs):
            error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
            self.integral += error * self.period_s
            return {"FyfDemand": -40000.0 * error - 200000.0 * self.integral}


    @pytest.mark.parametrize("bus", ["ideal", "loaded"])
    def test_my_controller_tracks(canhil_hil, bus):
        result = canhil_hil.run(Pi(), scenario="slc", bus=bus)
        assert result.passed
        assert result.metrics["rms_yaw_error_deg_s"] < LIMIT


    def test_the_bus_nobody_named(canhil_hil):
        assert canhil_hil.run(Pi(), duration_s=1.0).metrics["bus"]["name"] == EXPECTED_BUS
''')


# the user's own pytest session: this session's PYTEST_ADDOPTS (a CI's -q, --durations ...) is not the user's
USER_ENV = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}


def pytest_in(folder: Path, *args: str, limit: float = 0.5, bus: str = "loaded") -> subprocess.CompletedProcess:
    (folder / "test_my_controller.py").write_text(f"LIMIT = {limit!r}\nEXPECTED_BUS = {bus!r}\n" + USER_TEST)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args], cwd=folder,
                          capture_output=True, text=True, timeout=600, env=USER_ENV)


@pytest.mark.slow
def test_a_users_test_passes_on_ideal_and_loaded(tmp_path):
    done = pytest_in(tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "3 passed" in done.stdout and "canhil HIL" not in done.stdout


@pytest.mark.slow
def test_a_too_tight_threshold_fails_cleanly_with_the_metrics_shown_the_same_every_time(tmp_path):
    keep, report = tmp_path / "kept", tmp_path / "hil.xml"
    folder = tmp_path / "project"
    folder.mkdir()
    outputs = []
    for _ in range(2):
        # 0.37 deg/s: met on ideal (0.356), not on loaded (0.396)
        done = pytest_in(folder, f"--canhil-keep-traces={keep}", f"--junitxml={report}", limit=0.37)
        assert done.returncode == 1, done.stdout + done.stderr
        assert "1 failed, 2 passed" in done.stdout
        outputs.append(done.stdout)
    out = outputs[0]
    # the failure is the user's assertion, and the report carries the run's figures and its kept trace
    assert "assert 0.396" in out and "canhil HIL" in out
    assert re.search(r"rms_yaw_error_deg_s 0\.3961, peak_yaw_error_deg_s 1\.298", out)
    assert "verdict PASSED" in out and "loop_delay_bound: largest loop delay 16.176 ms" in out
    trace = Path(re.search(r"trace: (\S+)", out).group(1))
    assert trace.parent.parent == keep and trace.is_file() and "1A1#" in trace.read_text()
    kept = sorted(p.name for p in keep.iterdir())
    assert kept == ["test_my_controller.py_test_my_controller_tracks_loaded"]  # the failed test's only
    figures = [re.findall(r"rms_yaw_error_deg_s [\d.]+.*", o) for o in outputs]
    assert figures[0] == figures[1] and figures[0]  # deterministic run to run
    failure = [c for s in JUnitXml.fromfile(str(report)) for c in s if c.result][0]
    assert failure.name == "test_my_controller_tracks[loaded]"
    assert "canhil HIL" in failure.result[0].text and "rms_yaw_error_deg_s 0.3961" in failure.result[0].text


@pytest.mark.slow
def test_the_bus_option_is_the_default_of_runs_that_name_none(tmp_path):
    done = pytest_in(tmp_path, "--canhil-bus=ideal", "-k", "nobody", bus="ideal")
    assert done.returncode == 0 and "1 passed" in done.stdout, done.stdout + done.stderr


def test_the_plugin_loads_nothing_of_canhil_until_a_test_asks(tmp_path):
    (tmp_path / "test_other.py").write_text(textwrap.dedent('''
        import sys

        def test_nothing_of_canhil_is_loaded():
            loaded = sorted(m for m in sys.modules if m.startswith("canhil"))
            assert loaded == ["canhil", "canhil.pytest_plugin"], loaded
    '''))
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env=USER_ENV)
    assert done.returncode == 0, done.stdout + done.stderr
