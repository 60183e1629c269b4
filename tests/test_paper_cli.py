"""``canhil paper --quick`` end to end (what the README runs) and its one-line errors."""

from __future__ import annotations

import io
import json
import re
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from canhil.cli import main

CANDUMP = re.compile(r"^\(\d+\.\d{6}\) \S+ [0-9A-F]{3,8}#[0-9A-F]*$")
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("quick")
    stdout, stderr = io.StringIO(), io.StringIO()
    with redirect_stdout(stdout), redirect_stderr(stderr):
        rc = main(["paper", "--quick", "--out", str(out), "--jobs", "2"])
    return rc, stdout.getvalue(), stderr.getvalue(), out


def test_quick_run_succeeds_and_says_where_things_are(quick) -> None:
    rc, stdout, _, out = quick
    assert rc == 0
    assert f"figures: {out / 'figures'}" in stdout
    # where they really are and which of the paper's figures they are (the quick run draws Figures 2-8)
    assert "axle/ (the paper's Figures 2-8), loop_delay_histogram.png" in stdout
    assert str(out / "results.md") in stdout
    assert re.search(r"^loaded\s+\d+\.\d+\s+\d+\.\d+\s+20\.0\s+(yes|no)$", stdout, re.M)  # budget vs observed


def test_quick_run_writes_the_paper_figures_and_histogram(quick) -> None:
    out = quick[3]
    names = sorted(p.name for p in (out / "figures" / "axle").glob("*.png"))
    assert names == [f"fig{n:02d}_slc_{stem}.png" for n, stem in zip(range(2, 9), (
        "steer_request", "front_steer_angle", "front_lateral_force", "vx", "vy", "yaw_rate",
        "lateral_acceleration"))]
    for path in [*(out / "figures" / "axle").glob("*.png"), out / "figures" / "loop_delay_histogram.png"]:
        data = path.read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000, path
    assert not (out / "figures" / "wheel").exists()  # --quick runs the axle reading only


def test_quick_run_metrics_and_traces(quick) -> None:
    out = quick[3]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["quick"] and len(doc["runs"]) == 4
    assert {(r["law"], r["network"]) for r in doc["runs"]} == {
        (law, net) for law in ("hinf", "lqr-paper") for net in ("ideal", "loaded")}
    for run in doc["runs"]:
        m = run["metrics"]
        for key in ("rms_yaw_error_deg_s", "peak_yaw_error_deg_s", "max_abs_vy_m_s", "max_abs_ay_m_s2",
                    "max_abs_fyf_n", "time_at_saturation_s", "fyf_hf_rms_n"):
            assert isinstance(m[key], float), key
        assert set(m["loop_delay_s"]) >= {"min_s", "median_s", "p99_s", "max_s"}
        assert m["loop_delay_trace"]["agrees"]
        trace = out / run["trace"]
        lines = trace.read_text().splitlines()
        assert len(lines) > 1000 and all(CANDUMP.match(line) for line in lines[:200])
    loaded = doc["networks"]["loaded"]
    assert loaded["observed"]["max_s"] <= loaded["budget"]["total_s"]


def test_results_md_states_the_claims_with_numbers(quick) -> None:
    out = quick[3]
    text = (out / "results.md").read_text()
    doc = json.loads((out / "metrics.json").read_text())
    assert "### single lane change, axle reading" in text
    for claim in doc["claims"]:
        assert claim["statement"].replace("|", "\\|") in text
    c2 = next(c for c in doc["claims"] if c["id"] == "c2-oscillates")
    assert c2["verdict"] == "reproduced" and "N at" in c2["evidence"]
    hf = next(r for r in doc["runs"] if r["law"] == "lqr-paper" and r["network"] == "loaded")
    assert f"{hf['metrics']['fyf_hf_rms_n']:.1f}" in text  # the table shows this run's number


def _run(capsys, *argv: str) -> tuple[int, str]:
    rc = main(["paper", *argv])
    return rc, capsys.readouterr().err


def test_unwritable_output_folder_is_one_line_error(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, err = _run(capsys, "--quick", "--out", str(blocker / "out"))
    assert rc == 1 and err.count("\n") == 1
    assert err.startswith("canhil paper: error: cannot write the output folder") and str(blocker) in err


def test_unknown_manoeuvre_is_one_line_error(tmp_path: Path, capsys) -> None:
    rc, err = _run(capsys, "--scenario", "zigzag", "--out", str(tmp_path / "o"))
    assert rc == 1 and err.count("\n") == 1 and "unknown scenario 'zigzag'" in err
    assert not (tmp_path / "o").exists()  # nothing written before the input is checked


def test_unknown_bus_and_law_are_one_line_errors(tmp_path: Path, capsys) -> None:
    rc, err = _run(capsys, "--bus", "nowhere", "--out", str(tmp_path / "o"))
    assert rc == 1 and "unknown bus preset 'nowhere'" in err
    rc, err = _run(capsys, "--law", "pid", "--out", str(tmp_path / "o"))
    assert rc == 1 and "unknown law 'pid'" in err
    rc, err = _run(capsys, "--dbc", str(tmp_path / "absent.dbc"), "--out", str(tmp_path / "o"))
    assert rc == 1 and err.count("\n") == 1 and "absent.dbc does not exist" in err
    assert not (tmp_path / "o").exists()


def test_bad_jobs_is_an_argument_error(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["paper", "--jobs", "0"])
    assert exc.value.code == 2 and "must be from 1 to 64" in capsys.readouterr().err
