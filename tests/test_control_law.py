"""Controller files (load, save, validation, packaged defaults) and the discrete PI law."""

from __future__ import annotations

import json

import pytest

from canhil.control.law import (
    LAWS,
    ControllerFile,
    PiLaw,
    controller_from_dict,
    default_controller_path,
    load_controller,
    save_controller,
)
from canhil.errors import FileAccessError, InputError, ParseError


def _file(**changes) -> ControllerFile:
    base = dict(law="hinf", K=(0.0, -6000.0, -1000.0), u_max=1125.0, tau_max=0.02, gamma=3.1, rho=1.0,
                kappa=0.009, solver="CVXOPT", needs_vy=False,
                inner={"kind": "pi", "p1": 1e-6, "p2": 1e-4, "feedforward": False},
                vehicle={"m": 1500.0}, certificate=None, verification={"delay_margin_s": 0.3})
    base.update(changes)
    return ControllerFile(**base)


@pytest.mark.parametrize("law", LAWS)
def test_packaged_controller_files_load_and_are_consistent(law):
    cf = load_controller(default_controller_path(law))
    assert cf.law == law
    assert cf.needs_vy == law.startswith("lqr") and (cf.K[0] == 0.0) == (not cf.needs_vy)
    assert cf.u_max == cf.vehicle["u1max"] == 1125.0 and cf.tau_max == 0.02
    assert cf.vehicle.get("tau_max", cf.tau_max) == cf.tau_max  # files written before tau_max left the vehicle
    assert len(cf.verification["per_lambda"]) == 21
    assert cf.verification["ok"] == (law != "lqr-paper")
    assert (cf.delay_margin_s >= cf.tau_max) == cf.verification["ok"]
    if law.startswith("hinf"):
        assert cf.certificate["ok"] and cf.gamma > 0 and cf.solver
    else:
        assert cf.certificate is None and cf.gamma is None


def test_unknown_law_has_no_default_file():
    with pytest.raises(InputError, match="unknown law 'pid'"):
        default_controller_path("pid")


def test_save_and_load_round_trip(tmp_path):
    cf = _file()
    save_controller(cf, tmp_path / "c.json")
    again = load_controller(tmp_path / "c.json")
    assert again == cf
    assert json.loads((tmp_path / "c.json").read_text())["state"] == ["vy", "r_err", "int_r_err"]


def test_save_to_a_missing_folder_is_a_file_error(tmp_path):
    with pytest.raises(FileAccessError, match="cannot write controller file"):
        save_controller(_file(), tmp_path / "no" / "c.json")


def test_missing_file_is_a_file_error(tmp_path):
    with pytest.raises(FileAccessError, match="controller file .*absent.json does not exist"):
        load_controller(tmp_path / "absent.json")


def test_invalid_json_names_file_and_line(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{\n  "law": "hinf",\n  oops\n}\n')
    with pytest.raises(ParseError, match=r"bad\.json:3: not valid JSON"):
        load_controller(path)


@pytest.mark.parametrize(("change", "message"), [
    ({"K": None}, "missing field.*K"),
    ({"law": "pid"}, "field 'law': unknown law 'pid'"),
    ({"K": [0.0, -1.0]}, "field 'K' must be three finite numbers"),
    ({"K": [0.0, "x", 1.0]}, "field 'K'"),
    ({"K": [5.0, -1.0, -1.0]}, "vy gain must be 0"),
    ({"u_max": -3}, "field 'u_max' must be positive"),
    ({"tau_max": True}, "field 'tau_max' must be a finite number"),
    ({"state": ["r"]}, "field 'state'"),
    ({"needs_vy": "no"}, "field 'needs_vy'"),
    ({"inner": {"kind": "magic"}}, "field 'inner': 'kind' must be one of"),
    ({"inner": {"kind": "pi", "p1": 0, "p2": 1e-4}}, "field 'inner': 'p1' must be a positive number"),
    ({"verification": {}}, "lacks 'delay_margin_s'"),
    ({"vehicle": {}}, "field 'vehicle'"),
    ({"anti_windup": "maybe"}, "field 'anti_windup'"),
    ({"gamma": 0}, "field 'gamma' must be positive"),
])
def test_invalid_fields_are_named(tmp_path, change, message):
    data = _file().to_dict()
    for key, value in change.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    path = tmp_path / "c.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ParseError, match=message) as info:
        load_controller(path)
    assert str(info.value).startswith(f"{path}: ")


def test_a_controller_must_be_an_object():
    with pytest.raises(InputError, match="JSON object"):
        controller_from_dict([1, 2, 3])


def test_law_computes_k_xi_with_the_integral():
    law = PiLaw(_file(K=(0.0, -1000.0, -100.0)))
    step = law.update(r=0.1, r_ref=0.0, vy=None, dt=0.01)
    assert step.fyf_unclamped == pytest.approx(-1000.0 * 0.1 - 100.0 * 0.001)
    assert not step.saturated and step.fyf_demand == step.fyf_unclamped
    law.update(r=0.1, r_ref=0.0, vy=None, dt=0.01)
    assert law.integral == pytest.approx(0.002)
    law.reset()
    assert law.integral == 0.0


def test_full_state_law_needs_vy_and_uses_it():
    law = PiLaw(_file(law="lqr", needs_vy=True, K=(200.0, 0.0, 0.0)))
    with pytest.raises(InputError, match="needs the lateral velocity vy"):
        law.update(r=0.0, r_ref=0.0, vy=None, dt=0.01)
    assert law.update(r=0.0, r_ref=0.0, vy=0.5, dt=0.01).fyf_demand == pytest.approx(100.0)


def test_demand_is_clamped_and_the_integral_does_not_wind_up():
    law = PiLaw(_file(K=(0.0, -20000.0, -50000.0)))
    for _ in range(100):  # a yaw-rate error the actuator cannot remove: 0.1 rad/s for 1 s
        step = law.update(r=0.1, r_ref=0.0, vy=None, dt=0.01)
    assert step.saturated and step.fyf_demand == -1125.0 and step.fyf_unclamped < -1125.0
    assert law.integral == pytest.approx(0.0)  # saturated from the first period on: nothing integrated
    free = PiLaw(_file(K=(0.0, -20000.0, -50000.0), anti_windup="none"))
    for _ in range(100):
        free.update(r=0.1, r_ref=0.0, vy=None, dt=0.01)
    assert free.integral == pytest.approx(0.1)
    # once the error reverses, the clamped law leaves saturation at once; the wound-up one stays there
    assert not law.update(r=-0.01, r_ref=0.0, vy=None, dt=0.01).saturated
    assert free.update(r=-0.01, r_ref=0.0, vy=None, dt=0.01).fyf_demand == -1125.0


@pytest.mark.parametrize(("kwargs", "name"), [({"r": float("nan")}, "r"), ({"dt": 0.0}, "dt"),
                                               ({"r_ref": None}, "r_ref"), ({"vy": float("inf")}, "vy")])
def test_law_rejects_bad_inputs(kwargs, name):
    args = {"r": 0.0, "r_ref": 0.0, "vy": 0.0, "dt": 0.01, **kwargs}
    with pytest.raises(InputError, match=name):
        PiLaw(_file()).update(**args)


def test_law_module_starts_without_the_design_stack():
    import subprocess
    import sys

    code = ("import sys, canhil.control.law, canhil.control.inner; "
            "print(sorted(m for m in ('cvxpy', 'scipy', 'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
