"""The run matrix: controllers per reading of u1max, the laws compared, the output folder, one-run --json."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from canhil.cli import main
from canhil.control.design import BusRequirement
from canhil.control.law import LAWS
from canhil.errors import FileAccessError
from canhil.paper.experiment import (
    IMPROVED,
    PaperConfig,
    comparison_laws,
    designed_controllers,
    packaged_controllers,
    prepare_output,
)

LOADED = BusRequirement("loaded", 0.0257)


def test_wheel_reading_designs_for_twice_the_axle_limit() -> None:
    axle = packaged_controllers(("lqr", "lqr-paper"))
    wheel = designed_controllers(("lqr", "lqr-paper"), "wheel", LOADED)
    assert wheel.params.u_max == 2 * axle.params.u_max == 2250.0
    for law in ("lqr", "lqr-paper"):
        assert wheel.files[law].u_max == 2250.0 and wheel.source[law] == "designed"
        assert wheel.files[law].vehicle["u_max_reading"] == "wheel"
        assert axle.files[law].u_max == 1125.0 and axle.source[law] == "packaged"
    # a larger force limit makes the same LQR weights more aggressive: less delay margin
    assert wheel.files["lqr"].delay_margin_s < axle.files["lqr"].delay_margin_s


def test_a_law_that_cannot_be_designed_is_reported_not_fatal() -> None:
    cset = designed_controllers(("lqr", "no-such-law"), "wheel", LOADED)
    assert set(cset.files) == {"lqr"}
    assert "no-such-law" in cset.missing and "unknown law" in cset.missing["no-such-law"]


def test_comparison_includes_the_improved_design_when_it_ships() -> None:
    laws = comparison_laws()
    assert laws[:3] == ("hinf", "lqr-paper", "lqr")
    assert (IMPROVED in laws) == (IMPROVED in LAWS)


def test_quick_config_is_the_readme_short_version(tmp_path: Path) -> None:
    cfg = PaperConfig.quick_run(tmp_path, jobs=1)
    assert cfg.quick and cfg.manoeuvres == ("slc",) and cfg.laws == ("hinf", "lqr-paper")
    assert cfg.networks == ("ideal", "loaded") and cfg.readings == ("axle",) and cfg.jobs == 1


def test_output_folder_is_created_or_refused(tmp_path: Path) -> None:
    dirs = prepare_output(tmp_path / "a" / "b")
    assert dirs["figures"].is_dir() and dirs["traces"].is_dir() and not list(dirs["root"].glob(".canhil*"))
    (tmp_path / "plain").write_text("")
    with pytest.raises(FileAccessError, match="cannot write the output folder"):
        prepare_output(tmp_path / "plain")


def test_single_run_json_outcome(tmp_path: Path) -> None:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(["paper", "--scenario", "slc", "--law", "hinf", "--bus", "ideal", "--reading", "axle",
                   "--jobs", "1", "--out", str(tmp_path), "--json"])
    assert rc == 0 and err.getvalue() == ""  # the ideal bus cannot exceed tau_max: no warning
    doc = json.loads(out.getvalue())
    assert doc["runs"] == 1 and doc["results"] == str(tmp_path / "results.md")
    assert doc["networks"]["ideal"]["budget"]["total_s"] < 0.02
    assert {c["id"]: c["verdict"] for c in doc["claims"]}["c2-oscillates"] == "not run"
    assert (tmp_path / "traces" / "slc_hinf_ideal_axle.log").is_file()
