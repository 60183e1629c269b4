"""``canhil synth``: regenerates the packaged controller files, writes what a controller ECU needs, refuses
bad input with one-line errors."""

from __future__ import annotations

import json

import pytest

from canhil.cli import main
from canhil.control.law import LAWS, default_controller_path, load_controller
from canhil.vehicle.params import VehicleParams


@pytest.mark.parametrize("law", LAWS)
def test_synth_regenerates_the_packaged_file(tmp_path, capsys, law):
    out = tmp_path / f"{law}.json"
    # lqr-paper is kept to show the paper's oscillation: it fails the verification (exit 3, as codesign's "not
    # certified") and is written all the same
    assert main(["synth", "--law", law, "-o", str(out)]) == (3 if law == "lqr-paper" else 0)
    made, shipped = load_controller(out), load_controller(default_controller_path(law))
    assert made.law == shipped.law and made.needs_vy == shipped.needs_vy
    assert made.K == pytest.approx(shipped.K, rel=5e-3, abs=1e-6)
    assert made.delay_margin_s == pytest.approx(shipped.delay_margin_s, rel=5e-3)
    assert VehicleParams.from_dict(made.vehicle) == VehicleParams.from_dict(shipped.vehicle)
    assert made.inner == shipped.inner
    real, shipped_real = made.verification["real_loop"], shipped.verification["real_loop"]
    assert real["loop_delay_margin_s"] == pytest.approx(shipped_real["loop_delay_margin_s"], rel=5e-3)
    assert made.verification["ok"] == (real["loop_delay_margin_s"] >= real["required_s"]) == (law != "lqr-paper")
    if made.gamma is not None:
        assert made.gamma == pytest.approx(shipped.gamma, rel=1e-3)
        # the minimum-γ gain itself: γ within 0.1 % of γ_min, no back-off
        assert made.gamma == pytest.approx(made.raw["design"]["gamma_min"], rel=1e-3)
    if law == "hinf":
        assert made.K == pytest.approx((0.0, -25945.0, -4357.0), rel=0.05)
    text = capsys.readouterr().out
    assert "AFI delay margin (min over lambda)" in text and "real-loop margin" in text and str(out) in text


def test_synth_json_has_the_issue_field_names(tmp_path, capsys):
    assert main(["synth", "--law", "lqr", "--tau-max", "0.03", "--u-max", "2000", "--bus", "ideal", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("law", "state", "K", "gamma", "tau_max", "u_max", "rho", "kappa", "solver", "certificate",
                "verification", "vehicle", "inner"):
        assert key in data
    assert data["state"] == ["vy", "r_err", "int_r_err"] and data["output"] is None
    assert data["tau_max"] == 0.03 and data["u_max"] == 2000.0 and data["vehicle"]["u1max"] == 2000.0
    assert {"delay_margin_s", "per_lambda", "real_loop"} <= set(data["verification"])
    assert data["verification"]["real_loop"]["bus"] == "ideal"


def test_wheel_reading_doubles_the_axle_limit(capsys):
    assert main(["synth", "--law", "lqr", "--reading", "wheel", "--bus", "ideal", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["u_max"] == 2250.0 and data["vehicle"]["u_max_reading"] == "wheel"


def test_a_design_whose_real_loop_does_not_cover_the_bus_is_refused(tmp_path, capsys):
    # The Bryson weights on twice the force limit give a faster gain: real-loop margin ≈ 28 ms < 30.7 ms.
    # Not verified: exit 3 (codesign's "not certified"), the file is not written, one line on stderr says why.
    out = tmp_path / "c.json"
    assert main(["synth", "--law", "lqr", "--reading", "wheel", "--bus", "loaded", "-o", str(out)]) == 3
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "real-loop margin" in captured.err
    assert "bus loaded needs 30.7 ms" in captured.err
    assert "FAILS" in captured.out and "not written: lqr failed its verification" in captured.out
    assert not out.exists()


def test_paper_augmentation_is_refused(capsys):
    assert main(["synth", "--augmentation", "paper"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("canhil synth: error: the paper's 4-state augmentation") and "not stabilisable" in err


@pytest.mark.parametrize("argv", [
    ["--law", "pid"], ["--tau-max", "0"], ["--tau-max", "-0.02"], ["--u-max", "abc"], ["--rho", "nan"],
    ["--u-max", "inf"], ["--bogus"],
])
def test_bad_options_are_one_line_errors(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main(["synth", *argv])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err


def test_unwritable_output_is_a_one_line_error(tmp_path, capsys):
    assert main(["synth", "--law", "lqr", "-o", str(tmp_path / "missing" / "c.json")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("canhil synth: error: cannot write controller file") and err.count("\n") == 1
