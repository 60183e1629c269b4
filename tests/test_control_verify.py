"""Independent verification and the LQR baselines: checked against closed-form cases and the notes' numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canhil.control.lqr import LQR_R, design_lqr
from canhil.control.verify import dde_rightmost_root, delay_margin, ellipsoid_extent, verify_gain
from canhil.errors import DesignError, InputError
from canhil.vehicle.afi import design_model
from canhil.vehicle.params import VehicleParams

PARAMS = VehicleParams()
MODEL = design_model(PARAMS)


def test_delay_margin_of_an_integrator_loop_is_pi_over_2k():
    # ẋ = −k·x(t − τ) is stable iff k·τ < π/2: L(s) = k/s crosses over at ω = k with 90° of phase margin.
    k = 4.0
    A, B, K = np.zeros((1, 1)), np.ones((1, 1)), np.array([[-k]])
    dm = delay_margin(A, B, K)
    assert dm["delay_margin_s"] == pytest.approx(math.pi / (2 * k), rel=1e-9)
    assert dm["crossover_rad_s"] == pytest.approx(k, rel=1e-9)
    assert dm["phase_margin_deg"] == pytest.approx(90.0, rel=1e-9)
    at_margin = dde_rightmost_root(A, B @ K, math.pi / (2 * k))
    assert abs(at_margin.real) < 1e-8 and abs(at_margin.imag) == pytest.approx(k, rel=1e-8)


def test_dde_roots_cross_the_axis_at_the_delay_margin_of_the_vehicle_loop():
    K = design_lqr(MODEL.Aa, MODEL.Ba, u_max=PARAMS.u_max, R=1.0).K
    dm = delay_margin(MODEL.Aa, MODEL.Ba, K)["delay_margin_s"]
    below = dde_rightmost_root(MODEL.Aa, MODEL.Ba @ K, 0.95 * dm)
    above = dde_rightmost_root(MODEL.Aa, MODEL.Ba @ K, 1.05 * dm)
    assert below.real < 0 < above.real


def test_unstable_delay_free_loop_has_zero_margin():
    assert delay_margin(np.zeros((1, 1)), np.ones((1, 1)), np.array([[1.0]]))["delay_margin_s"] == 0.0


def test_bryson_lqr_has_a_delay_margin_near_80ms_for_every_lambda():
    d = design_lqr(MODEL.Aa, MODEL.Ba, u_max=PARAMS.u_max, R=LQR_R["lqr"])
    result = verify_gain(MODEL.Aa, MODEL.Ba, MODEL.Ea, MODEL.Fa, d.K, tau_max=0.02)
    assert result["ok"]
    assert 0.07 < result["delay_margin_s"] < 0.09
    assert result["dde_max_real_at_tau"] < 0


def test_bryson_lqr_dde_check_agrees_with_its_margin_at_every_delay():
    # the DDE check once reported a spurious unstable root at a 5 ms delay (a stalled Newton iterate)
    d = design_lqr(MODEL.Aa, MODEL.Ba, u_max=PARAMS.u_max, R=LQR_R["lqr"])
    margin = verify_gain(MODEL.Aa, MODEL.Ba, MODEL.Ea, MODEL.Fa, d.K, tau_max=0.02)["delay_margin_s"]
    for tau in (0.001, 0.002, 0.005, 0.01, 0.04, 0.07, 0.9 * margin, 1.1 * margin):
        result = verify_gain(MODEL.Aa, MODEL.Ba, MODEL.Ea, MODEL.Fa, d.K, tau_max=tau)
        assert bool(result["dde_max_real_at_tau"] < 0) == bool(tau < margin), tau


def test_paper_like_lqr_is_unstable_at_20ms_and_oscillates_near_12hz():
    d = design_lqr(MODEL.Aa, MODEL.Ba, u_max=PARAMS.u_max, R=LQR_R["lqr-paper"])
    result = verify_gain(MODEL.Aa, MODEL.Ba, MODEL.Ea, MODEL.Fa, d.K, tau_max=0.02)
    assert not result["ok"]
    assert result["delay_margin_s"] < 0.02 and result["max_pole_real"] < 0  # stable without delay only
    nominal = result["per_lambda"][len(result["per_lambda"]) // 2]
    assert nominal["lambda"] == 0.0 and nominal["dde_max_real_at_tau"] > 0
    assert 11.0 < nominal["dde_freq_hz_at_tau"] < 16.0


def test_lqr_gain_is_scaled_back_to_newtons():
    d = design_lqr(MODEL.Aa, MODEL.Ba, u_max=PARAMS.u_max, R=1.0)
    np.testing.assert_allclose(d.K, d.K_scaled * PARAMS.u_max)
    assert d.K[0, 1] < 0 and d.K[0, 2] < 0


@pytest.mark.parametrize(("kwargs", "field"), [({"u_max": 0.0}, "u_max"), ({"R": -1.0}, "R"),
                                               ({"Q": (1.0, 2.0)}, "Q")])
def test_lqr_bad_input_names_the_field(kwargs, field):
    args = {"u_max": PARAMS.u_max, "R": 1.0, **kwargs}
    with pytest.raises(InputError, match=field):
        design_lqr(MODEL.Aa, MODEL.Ba, **args)


def test_lqr_refuses_an_unstabilisable_plant():
    A = np.zeros((3, 3))
    with pytest.raises(DesignError, match="not stabilisable"):
        design_lqr(A, np.array([[1.0], [0.0], [0.0]]), u_max=1.0, R=1.0, Q=(1.0, 1.0, 1.0))


def test_ellipsoid_extent():
    X = np.diag([4.0, 1.0, 0.25])
    ext = ellipsoid_extent(X, rho=4.0)
    assert ext["half_width"] == pytest.approx([4.0, 2.0, 1.0])
    assert ext["semi_axes"] == pytest.approx([1.0, 2.0, 4.0])


def test_dde_root_is_a_root_not_a_stalled_newton_step():
    # A min-γ gain for τ̄ = 23 ms: at λ = 0.9 Newton once stalled at s ≈ 0.175 + 0.05j (σ_min 0.2, not a root)
    # and the stable loop (delay margin 116 ms) was reported unstable.
    K = np.array([[0.0, -22139.70854053432, -3506.425373501615]])
    for lam in (0.8, 0.9, 1.0):
        A = MODEL.Aa + lam * (MODEL.Ea @ MODEL.Fa)
        root = dde_rightmost_root(A, MODEL.Ba @ K, 0.0231902)
        M = root * np.eye(3) - A - MODEL.Ba @ K * np.exp(-root * 0.0231902)
        assert root.real < 0 and np.linalg.svd(M, compute_uv=False)[-1] < 1e-6
