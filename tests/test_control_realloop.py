"""The real-loop model against the code that really runs: the nonlinear plant, PiLaw and the inner loop.

The independent linearisation perturbs the actual objects (:class:`canhil.vehicle.plant.Plant` with its RK4 and
exact actuator, :class:`canhil.control.law.PiLaw`, the inner loop from :func:`make_inner_loop`) over one
controller period with the command switching a loop delay after the sample, as the vehicle ECU applies it, and
takes the Jacobian of that one-period map by central differences. Nothing of :mod:`canhil.control.realloop`
is used to build it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from canhil.control.inner import make_inner_loop
from canhil.control.law import LAWS, ControllerFile, PiLaw, default_controller_path, load_controller
from canhil.control.realloop import RealLoop, simulate_linear
from canhil.control.verify import delay_margin
from canhil.vehicle.afi import design_model
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import Plant
from canhil.vehicle.tyre import make_tyre

STEPS = (1e-4, 1e-5, 1e-6, 1e-6, 1e-5)  # vy, r, δ, law integral, inner integral; commands like δ


class NumericLoop:
    """The one-period map of the running code, z_k → z_{k+1}, z = [vy, r, δ, I, J, v_{k−1} … v_{k−d−1}]."""

    def __init__(self, cf: ControllerFile, lam: float, tau: float) -> None:
        base = VehicleParams.from_dict(cf.vehicle)
        self.params = base.replace(cr0=base.cr0 * (1 + lam * base.cr_uncertainty), cf=base.cf)
        self.cf, self.T = cf, float(cf.inner.get("period_s", 0.01))
        self.d = int(math.floor(tau / self.T + 1e-12))
        self.f = tau - self.d * self.T
        self.n = 5 + self.d + 1
        front = make_tyre(base.tyre_model, base.cf, base.mu, base.fzf)
        self.slip = front.slip

    def step(self, z: np.ndarray) -> np.ndarray:
        p, cf = self.params, self.cf
        plant = Plant(p)
        plant.set_motion(z[0], z[1], z[2])
        queue = list(z[5:])  # [v_{k−1}, …, v_{k−d−1}]
        plant.set_steer_command(queue[-1])
        out = plant.outputs()
        law = PiLaw(cf)
        law.integral = z[3]
        inner = make_inner_loop(cf.inner, cf_front=VehicleParams.from_dict(cf.vehicle).cf, lf=p.lf,
                                slip_for_force=self.slip)
        if hasattr(inner, "integral"):  # the PI force loop; the tyre inversion has no state
            inner.integral = z[4]
        step = law.update(out.r, 0.0, out.vy if cf.needs_vy else None, self.T)
        v = inner.update(step.fyf_demand, out.fyf, out.r, out.vy, out.vx, self.T)
        plant.advance_to(self.f)
        plant.set_steer_command(v if self.d == 0 else queue[self.d - 1])
        plant.advance_to(self.T)
        o = plant.outputs()
        return np.array([o.vy, o.r, o.delta, law.integral, getattr(inner, "integral", 0.0), v, *queue[:-1]])

    def jacobian(self) -> np.ndarray:
        h = np.array(list(STEPS) + [STEPS[2]] * (self.n - 5))
        cols = []
        for i in range(self.n):
            e = np.zeros(self.n)
            e[i] = h[i]
            cols.append((self.step(e) - self.step(-e)) / (2 * h[i]))
        return np.array(cols).T


def numeric_margin(cf: ControllerFile, lam: float, guess: float) -> tuple[float, float]:
    """The loop delay at which the running code's one-period map reaches spectral radius 1 (bisection
    around ``guess``), and the frequency of its critical eigenvalue."""
    def radius(tau: float) -> tuple[float, complex]:
        eig = np.linalg.eigvals(NumericLoop(cf, lam, tau).jacobian())
        z = eig[np.argmax(np.abs(eig))]
        return abs(z), z

    lo, hi = 0.7 * guess, 1.3 * guess
    assert radius(lo)[0] < 1 < radius(hi)[0]
    while hi - lo > 1e-5:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if radius(mid)[0] >= 1 else (mid, hi)
    z = radius(hi)[1]
    T = float(cf.inner.get("period_s", 0.01))
    return hi, abs(math.atan2(z.imag, z.real)) / (2 * math.pi * T)


@pytest.fixture(scope="module")
def files() -> dict[str, ControllerFile]:
    return {law: load_controller(default_controller_path(law)) for law in LAWS}


@pytest.mark.parametrize("law", LAWS)
def test_packaged_real_loop_margin_agrees_with_the_running_code(files, law):
    cf = files[law]
    real = cf.verification["real_loop"]
    lam = real["worst_lambda"]
    margin, freq = numeric_margin(cf, lam, real["loop_delay_margin_s"])
    assert margin == pytest.approx(real["loop_delay_margin_s"], rel=0.05)
    assert freq == pytest.approx(real["crossover_hz"], rel=0.05)
    # and the file's numbers are what the model gives now (a file cannot carry a stale or edited verification)
    fresh = RealLoop.from_file(cf.vehicle, cf.inner, cf.K).margin(lam)
    assert fresh["loop_delay_margin_s"] == pytest.approx(real["loop_delay_margin_s"], rel=1e-6)


def test_the_model_transition_is_the_running_codes_jacobian(files):
    # Stronger than agreeing margins: the matrices themselves, at a delay with a fractional part.
    cf = files["hinf"]
    tau = 0.0237
    numeric = NumericLoop(cf, 1.0, tau).jacobian()
    model = RealLoop.from_file(cf.vehicle, cf.inner, cf.K).transition(1.0, tau)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(model)),
                               np.sort_complex(np.linalg.eigvals(numeric)), atol=2e-3)


def test_sampled_data_simulation_at_the_margin_rings_at_the_crossover(files):
    for law in ("hinf", "lqr-paper"):
        cf = files[law]
        real = cf.verification["real_loop"]
        loop = RealLoop.from_file(cf.vehicle, cf.inner, cf.K)
        at = simulate_linear(loop, real["worst_lambda"], real["loop_delay_margin_s"])
        assert at["frequency_hz"] == pytest.approx(real["crossover_hz"], rel=0.03)
        assert abs(at["growth_per_s"]) < 0.01  # neither decays nor grows: it is the margin
        beyond = simulate_linear(loop, real["worst_lambda"], 1.1 * real["loop_delay_margin_s"])
        assert beyond["growth_per_s"] > 0.05


def test_real_loop_costs_margin_against_the_afi_model(files):
    for law in LAWS:
        cf = files[law]
        assert cf.verification["real_loop"]["loop_delay_margin_s"] < cf.verification["delay_margin_s"]


def test_a_large_integral_gain_can_pass_the_afi_check_and_be_unstable_in_the_real_loop(files):
    cf, K = files["hinf"], (0.0, -30e3, -420e3)
    m = design_model(VehicleParams.from_dict(cf.vehicle))
    assert delay_margin(m.Aa_at(-1.0), m.Ba, np.array([K]))["delay_margin_s"] > 0.04
    real = RealLoop.from_file(cf.vehicle, cf.inner, K).margin(-1.0)
    assert real["loop_delay_margin_s"] < 0.005  # unstable already with the loop delay of an unloaded bus


def test_tyre_inversion_inner_loop_model_matches_the_running_code(files):
    cf = files["lqr"]  # the inversion needs vy, which the full-state law has
    inv = cf.replace(inner={"kind": "inversion", "period_s": 0.01}, raw=None)
    loop = RealLoop.from_file(inv.vehicle, inv.inner, inv.K)
    for tau in (0.0, 0.0137):
        model = max(abs(np.linalg.eigvals(loop.transition(-1.0, tau))))
        numeric = max(abs(np.linalg.eigvals(NumericLoop(inv, -1.0, tau).jacobian())))
        assert model == pytest.approx(numeric, rel=1e-3)
    margin = loop.margin(-1.0)
    assert margin["loop_delay_margin_s"] == pytest.approx(
        numeric_margin(inv, -1.0, margin["loop_delay_margin_s"])[0], rel=0.05)
