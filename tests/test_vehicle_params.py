"""Bad vehicle parameters are refused with an InputError that names the field."""

from __future__ import annotations

import math

import pytest

from canhil.errors import InputError
from canhil.vehicle.params import VehicleParams


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("m", 0.0), ("m", -1500.0), ("iz", 0.0), ("lf", -1.3), ("lr", 0.0), ("cr0", 0.0), ("cr0", -45000.0),
        ("cf", -1.0), ("mu", 0.0), ("vx", -30.0), ("steer_max", 0.0), ("steer_max", 2.0),
        ("steer_rate_max", 0.0), ("steer_lag", -0.02), ("dt", 0.0), ("u1max", -1.0),
        ("m", math.nan), ("iz", math.inf), ("m", True), ("cr_uncertainty", 1.0),
        ("tyre_model", "magic"), ("u_max_reading", "both"),
    ],
)
def test_bad_value_names_the_field(field: str, value: object) -> None:
    with pytest.raises(InputError, match=repr(field)):
        VehicleParams(**{field: value})


def test_unknown_field_from_dict_is_named() -> None:
    with pytest.raises(InputError, match="mass"):
        VehicleParams.from_dict({"mass": 1500.0})


def test_defaults_are_table_1_with_derived_front_stiffness() -> None:
    p = VehicleParams()
    assert (p.m, p.iz, p.lf, p.lr, p.vx, p.mu, p.cr0) == (1500.0, 2500.0, 1.3, 1.4, 30.0, 0.3, 45000.0)
    understeer = p.m / p.l**2 * (p.lr / p.cf - p.lf / p.cr0)
    assert understeer == pytest.approx(p.kus, rel=1e-12)
    assert p.fzf + p.fzr == pytest.approx(p.m * 9.81)


def test_the_delay_bound_is_not_a_vehicle_parameter():
    # the controller file is the one source of tau_max; files that also carry it in "vehicle" still load
    assert not hasattr(VehicleParams(), "tau_max")
    assert VehicleParams.from_dict({**VehicleParams().to_dict(), "tau_max": 0.02}) == VehicleParams()
