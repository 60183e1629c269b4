"""A controller file is re-verified at load: hand-edited gains or verification numbers are refused."""

from __future__ import annotations

import json

import pytest

from canhil.cli import main
from canhil.control.law import LAWS, controller_from_dict, default_controller_path, load_controller
from canhil.control.model import DesignPlant
from canhil.control.reverify import reverify
from canhil.errors import InputError
from canhil.vehicle.afi import design_model
from canhil.vehicle.params import VehicleParams


def _afi(cf) -> DesignPlant:
    m = design_model(VehicleParams.from_dict(cf.vehicle))
    return DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca)


def _packaged(law: str) -> dict:
    return json.loads(default_controller_path(law).read_text())


@pytest.mark.parametrize("law", LAWS)
def test_every_packaged_file_passes_its_own_reverification(law):
    cf = load_controller(default_controller_path(law))
    fresh = reverify(cf, _afi(cf))
    assert fresh["radius_below"] < 1.0 <= fresh["radius_above"]
    assert fresh["crossover_hz"] == pytest.approx(cf.verification["real_loop"]["crossover_hz"], rel=0.02)


@pytest.mark.parametrize("law", ["hinf", "lqr", "hinf-tracking"])
def test_an_edited_gain_is_refused_naming_the_field(law):
    data = _packaged(law)
    data["K"][2] *= 1.02  # a 2 % tweak of the integral gain
    cf = controller_from_dict(data)
    with pytest.raises(InputError, match="'K'"):
        reverify(cf, _afi(cf))


def test_an_edited_margin_is_refused_naming_the_field():
    data = _packaged("lqr-paper")
    data["verification"]["real_loop"]["loop_delay_margin_s"] = 0.05  # claims to cover the loaded bus
    cf = controller_from_dict(data)
    with pytest.raises(InputError, match="verification.real_loop.loop_delay_margin_s"):
        reverify(cf, _afi(cf))


def test_a_file_without_real_loop_verification_is_refused():
    data = _packaged("hinf")
    del data["verification"]["real_loop"]
    cf = controller_from_dict(data)
    with pytest.raises(InputError, match="verification.real_loop"):
        reverify(cf, _afi(cf))


def test_sim_refuses_a_hand_edited_file_in_one_line(capsys, tmp_path):
    data = _packaged("hinf")
    data["K"][1] = -40000.0
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    assert main(["sim", "--controller", str(path), "--bus", "ideal", "--duration", "0.2"]) != 0
    err = capsys.readouterr().err
    assert str(path) in err and "field 'K'" in err and err.count("\n") == 1 and "Traceback" not in err


def test_an_edited_lqr_gain_is_refused_in_one_line(capsys, tmp_path):
    data = _packaged("lqr")
    data["K"][1] *= 1.01
    path = tmp_path / "lqr.json"
    path.write_text(json.dumps(data))
    assert main(["sim", "--controller", str(path), "--bus", "ideal", "--duration", "0.2"]) != 0
    err = capsys.readouterr().err
    assert "'K'" in err and err.count("\n") == 1


def test_sim_runs_it_with_unverified_and_every_summary_says_so(capsys, tmp_path):
    data = _packaged("hinf")
    data["K"][1] = -40000.0
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    argv = ["sim", "--controller", str(path), "--bus", "ideal", "--duration", "0.2", "--unverified"]
    assert main(argv) == 0
    assert "NOT re-verified" in capsys.readouterr().out
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["controller_verified"] is False
