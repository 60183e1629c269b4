"""Tyre models: linear slope, saturation at mu*Fz, and the inverse used by the tyre-inversion force loop."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from canhil.errors import InputError
from canhil.vehicle.tyre import TYRE_MODELS, lateral_force, make_tyre, slip_for_force

MODELS = sorted(TYRE_MODELS)
C, MU, FZ = 36261.0, 0.3, 7630.0


@pytest.mark.parametrize("model", MODELS)
def test_small_slip_gives_cornering_stiffness(model: str) -> None:
    alpha = 1e-5
    assert lateral_force(alpha, C, MU, FZ, model) == pytest.approx(C * alpha, rel=1e-3)
    assert lateral_force(-alpha, C, MU, FZ, model) == pytest.approx(-C * alpha, rel=1e-3)


@pytest.mark.parametrize("model", MODELS)
def test_force_peaks_at_mu_fz_and_never_exceeds_it(model: str) -> None:
    tyre = make_tyre(model, C, MU, FZ)
    forces = [tyre.force(k * 1e-3) for k in range(-1500, 1501)]
    assert max(forces) <= MU * FZ * (1 + 1e-12)
    assert min(forces) >= -MU * FZ * (1 + 1e-12)
    assert tyre.force(tyre.peak_slip) == pytest.approx(MU * FZ, rel=1e-12)
    assert tyre.force(-tyre.peak_slip) == pytest.approx(-MU * FZ, rel=1e-12)
    # strictly rising up to the peak
    rising = [tyre.force(tyre.peak_slip * k / 100) for k in range(101)]
    assert all(b > a for a, b in itertools.pairwise(rising))


def test_fiala_stays_at_mu_fz_beyond_sliding_and_pacejka_falls_off() -> None:
    fiala, pacejka = make_tyre("fiala", C, MU, FZ), make_tyre("pacejka", C, MU, FZ)
    assert fiala.force(0.5) == MU * FZ
    assert 0.85 * MU * FZ < pacejka.force(1.0) < 0.99 * MU * FZ


def test_peak_slip_of_brush_model_is_textbook() -> None:
    assert make_tyre("fiala", C, MU, FZ).peak_slip == pytest.approx(math.atan(3 * MU * FZ / C))


@pytest.mark.parametrize("model", MODELS)
@given(fraction=st.floats(min_value=-0.999, max_value=0.999))
def test_slip_for_force_inverts_the_unsaturated_branch(model: str, fraction: float) -> None:
    fy = fraction * MU * FZ
    alpha = slip_for_force(fy, C, MU, FZ, model)
    assert abs(alpha) <= make_tyre(model, C, MU, FZ).peak_slip
    assert lateral_force(alpha, C, MU, FZ, model) == pytest.approx(fy, rel=1e-9, abs=1e-6)


@pytest.mark.parametrize("model", MODELS)
def test_slip_for_saturated_force_is_the_peak_slip(model: str) -> None:
    peak = make_tyre(model, C, MU, FZ).peak_slip
    assert slip_for_force(MU * FZ, C, MU, FZ, model) == peak
    assert slip_for_force(-5 * MU * FZ, C, MU, FZ, model) == -peak
    assert slip_for_force(0.0, C, MU, FZ, model) == 0.0


@pytest.mark.parametrize(("name", "args"), [
    ("c_alpha", (0.0, MU, FZ)), ("c_alpha", (-C, MU, FZ)), ("mu", (C, 0.0, FZ)), ("fz", (C, MU, -1.0)),
    ("fz", (C, MU, math.nan)),
])
def test_bad_tyre_parameters_name_the_field(name: str, args: tuple[float, float, float]) -> None:
    with pytest.raises(InputError, match=name):
        lateral_force(0.01, *args)


def test_unknown_model_lists_the_known_ones() -> None:
    with pytest.raises(InputError, match=r"unknown tyre model 'dugoff' \(known: fiala, pacejka\)"):
        slip_for_force(100.0, C, MU, FZ, "dugoff")
