"""H∞ synthesis: the corrected Theorems 1-2 reach the design notes' numbers, and their certificates hold."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

import canhil.control.synthesis as synthesis
from canhil.control.lmi import LmiPoint, check_certificate
from canhil.control.model import DesignPlant, require_stabilisable, uncontrollable_modes
from canhil.control.synthesis import design_hinf
from canhil.control.verify import verify_gain
from canhil.errors import DesignError, InputError
from canhil.vehicle.afi import design_model, paper_augmentation
from canhil.vehicle.params import VehicleParams

PARAMS = VehicleParams()
U_MAX = PARAMS.u_max


@pytest.fixture(scope="module")
def plant() -> DesignPlant:
    m = design_model(PARAMS)
    return DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca)


@pytest.fixture(scope="module")
def design(plant):
    return design_hinf(plant, tau_max=0.02, u_max=U_MAX, rho=1.0)


def test_paper_augmentation_is_refused_as_unstabilisable():
    A, B = paper_augmentation(PARAMS)
    assert uncontrollable_modes(A, B) == [0j]  # the double integrator at s = 0, reported once
    with pytest.raises(DesignError, match=r"not stabilisable: PBH rank .* = 3 < 4 at s = 0"):
        require_stabilisable(A, B)


def test_paper_augmentation_is_refused_by_the_synthesis(plant):
    A, B = paper_augmentation(PARAMS)
    four = DesignPlant(A, B, np.vstack([plant.E[:2], [[0.0], [0.0]]]), np.hstack([plant.F[:, :2], [[0.0, 0.0]]]),
                       np.vstack([np.eye(2), np.zeros((2, 2))]), np.array([[0, 1, 0, 0], [0, 0, 0, 1.0]]))
    with pytest.raises(DesignError, match="not stabilisable"):
        design_hinf(four, tau_max=0.02, u_max=U_MAX)


def test_three_state_design_is_feasible_at_20ms_with_gamma_near_3(design):
    assert 2.85 < design.gamma_state_feedback < 2.98
    assert design.gamma_state_feedback <= design.gamma_min + 1e-6  # output feedback cannot beat state feedback
    assert 2.93 < design.gamma_min < 3.05
    assert design.gamma == pytest.approx(design.gamma_min, rel=1e-3)  # the min-γ gain, no back-off
    assert 1e-3 < design.kappa < 0.05
    assert design.solver in synthesis.SOLVERS
    assert design.K[0, 0] == 0.0  # output feedback: no vy gain
    assert design.K[0, 1] < 0 and design.K[0, 2] < 0  # yaw-rate excess → negative front force
    np.testing.assert_allclose(design.K, design.K_scaled * U_MAX)


def test_final_gain_is_the_minimum_gamma_gain_not_a_weaker_one(design):
    # The min-γ output-feedback gain of the corrected Theorem 2 (CVXOPT and Clarabel agree within ~4 %); a
    # margin-maximising second step would shrink it about fourfold and stop the controller tracking.
    np.testing.assert_allclose(design.K[0, 1:], [-25945.0, -4357.0], rtol=0.05)


def test_final_certificate_holds_and_a_wrong_gain_fails_it(design, plant):
    ps = design.lmi_plant
    np.testing.assert_array_equal(ps.B, plant.B * U_MAX)  # z = ξ: no state scaling
    cert = check_certificate(ps, design.point, kappa=design.kappa, tau=0.02, rho=1.0)
    assert cert["ok"] and max(cert["vertex_max_eig"].values()) < 0
    p = design.point
    wrong = LmiPoint(p.X, p.Qb, p.S1, p.S2, p.S3, {"H": p.Y["H"], "K": 10 * p.Y["K"]}, p.eps, p.g)
    assert not check_certificate(ps, wrong, kappa=design.kappa, tau=0.02, rho=1.0)["ok"]
    too_large_region = check_certificate(ps, design.point, kappa=design.kappa, tau=0.02, rho=4.0)
    assert too_large_region["saturation_max_eig"] > 0 and not too_large_region["ok"]


def test_final_gain_delay_margin_covers_tau_for_every_lambda(design, plant):
    result = verify_gain(plant.A0, plant.B, plant.E, plant.F, design.K, tau_max=0.02)
    assert result["ok"]
    assert [row["lambda"] for row in result["per_lambda"]][::10] == [-1.0, 0.0, 1.0]
    for row in result["per_lambda"]:
        assert row["delay_margin_s"] >= 0.02
        assert row["max_pole_real"] < 0 and row["dde_max_real_at_tau"] < 0


def test_gamma_grows_with_the_delay_bound(plant):
    # At a fixed κ the LMI only gets harder as τ̄ grows, so the minimal γ must not fall; it must rise.
    gammas = [synthesis._Sdp(plant.scaled(U_MAX), tau, 1.0).solve(0.008).gamma for tau in (0.001, 0.02, 0.05)]
    assert gammas[0] < gammas[1] < gammas[2]
    assert 2.6 < gammas[0] < 2.9 and 2.9 < gammas[1] < 3.0 and 3.5 < gammas[2] < 4.1


def test_descriptor_multiplier_kappa_one_is_infeasible(plant):
    sdp = synthesis._Sdp(plant.scaled(U_MAX), 0.02, 1.0)
    assert sdp.solve(1.0) is None
    assert sdp.solve(0.008) is not None


def test_infeasible_delay_bound_fails_with_a_clear_message(plant):
    with pytest.raises(DesignError, match=r"no certified design exists at tau_max = 0.2 s"):
        design_hinf(plant, tau_max=0.2, u_max=U_MAX, output_feedback=False)


def test_a_solution_whose_certificate_fails_is_not_a_design(plant, monkeypatch):
    def failing(*args, **kwargs):
        return {"ok": False}

    monkeypatch.setattr(synthesis, "check_certificate", failing)
    monkeypatch.setattr(synthesis, "KAPPA_RANGE", (0.004, 0.016))
    with pytest.raises(DesignError, match="no certified design"):
        design_hinf(plant, tau_max=0.02, u_max=U_MAX, output_feedback=False)


def test_a_solver_stopping_with_an_arithmetic_error_leaves_the_next_to_try(plant, monkeypatch):
    solve = cp.Problem.solve

    def cvxopt_divides_by_zero(problem, *args, solver=None, **kwargs):
        if solver == "CVXOPT":  # as CVXOPT's scaling update does on some problems, unwrapped by cvxpy
            raise ZeroDivisionError("float division by zero")
        return solve(problem, *args, solver=solver, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", cvxopt_divides_by_zero)
    monkeypatch.setattr(synthesis, "KAPPA_RANGE", (0.004, 0.016))
    found = design_hinf(plant, tau_max=0.02, u_max=U_MAX, output_feedback=False)
    assert found.solver == "CLARABEL" and found.certificate["ok"]


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"tau_max": 0.0}, "tau_max"), ({"tau_max": -0.01}, "tau_max"), ({"u_max": 0.0}, "u_max"),
    ({"u_max": float("nan")}, "u_max"), ({"rho": -1.0}, "rho"),
])
def test_bad_bounds_are_refused_naming_the_field(plant, kwargs, field):
    args = {"tau_max": 0.02, "u_max": U_MAX, **kwargs}
    with pytest.raises(InputError, match=field):
        design_hinf(plant, **args)


def test_design_plant_checks_shapes():
    with pytest.raises(InputError, match="'B'"):
        DesignPlant(np.eye(3), np.ones((2, 1)), np.ones((3, 1)), np.ones((1, 3)), np.ones((3, 2)), np.ones((2, 3)))


def test_state_scaling_leaves_the_lmi_problem_unchanged(plant):
    weighted = DesignPlant(plant.A0, plant.B, plant.E, plant.F, plant.Bw, plant.C, Cz=np.diag([0.5, 100.0, 100.0]))
    T = weighted.output_scaling()
    np.testing.assert_allclose(T, np.diag([2.0, 0.01, 0.01]))
    ps = weighted.scaled(U_MAX)
    plain = synthesis._Sdp(ps, 0.02, 1.0).solve(0.03)
    scaled = synthesis._Sdp(ps.in_coordinates(T), 0.02, 1.0).solve(0.03)
    # Equal up to the fixed strictness margin (⪯ −1e-7·I is not coordinate-free, and unscaled X is ~1e-5):
    assert scaled.gamma == pytest.approx(plain.gamma, rel=3e-3)
    assert scaled.gamma <= plain.gamma
    np.testing.assert_allclose(ps.in_coordinates(T).Cz, np.eye(3))


def test_gamma_trades_against_the_certified_region(plant):
    # A larger ellipsoid Ω(P, ρ) must fit where |H·ξ| ≤ u_max: fewer certificates qualify, so γ cannot fall.
    ps = plant.scaled(U_MAX)
    gammas = [synthesis._Sdp(ps, 0.02, rho).solve(0.008).gamma for rho in (0.25, 1.0, 4.0)]
    assert gammas[0] <= gammas[1] + 1e-6 <= gammas[2] + 2e-6
    assert gammas[2] > gammas[0] * 1.001
