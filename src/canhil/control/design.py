"""From a law name and a design plant to a verified controller file (what ``canhil synth`` writes).

Each law is a row of :data:`LAW_TABLE`; a design is accepted only if its gain passes the independent
verification (:mod:`canhil.control.verify`), except the baseline kept on purpose to show the paper's
oscillation (``lqr-paper``), whose file records the failed verification.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from canhil.control.law import STATE, ControllerFile
from canhil.control.lqr import BRYSON_STATE_WEIGHTS, LQR_R, design_lqr
from canhil.control.model import DesignPlant
from canhil.control.synthesis import design_hinf
from canhil.control.verify import ellipsoid_extent, verify_gain
from canhil.errors import DesignError, InputError

STATE_UNITS = ("m/s", "rad/s", "rad")
GAIN_UNITS = ("N/(m/s)", "N/(rad/s)", "N/rad")


@dataclass(frozen=True)
class LawSpec:
    kind: str  # "hinf" or "lqr"
    needs_vy: bool
    must_verify: bool  # a failed verification is a DesignError
    description: str
    performance: tuple[float, float, float] | None = None  # H∞ output z = diag(·)·ξ; None: z = ξ (the paper)


LAW_TABLE: dict[str, LawSpec] = {
    "hinf": LawSpec("hinf", False, True,
                    "Controller 1: robust H-infinity static output feedback on [r - r_d, int(r - r_d)] "
                    "(Theorem 2, two-step), delay tau_max, saturation |Fyf| <= u_max, rear stiffness +-40 %"),
    # Beyond the paper: z = ξ weighs vy (~0.5 m/s) far above the yaw-rate error (~0.03 rad/s), so Controller 1
    # tracks loosely. Weighing 0.01 rad/s of yaw-rate error and 0.01 rad of its integral like 2 m/s of vy
    # makes the same LMIs trade the disturbance gain for tracking: closed around the plant with a 20 ms delay
    # the RMS yaw-rate error drops to about 40 % of Controller 1's in both lane changes, with |Fyf| below
    # u_max and a delay margin near 85 ms. Heavier weights track better still but push |Fyf| over u_max.
    "hinf-weighted": LawSpec("hinf", False, True,
                             "Improved robust H-infinity SOF: same LMIs and structure as hinf, performance "
                             "output z = [vy / 2 m/s, r_err / 0.01 rad/s, int(r_err) / 0.01 rad]",
                             performance=(0.5, 100.0, 100.0)),
    "lqr": LawSpec("lqr", True, True,
                   "Controller 2, Bryson tuning: full-state LQR (needs vy), R = 1 on Fyf/u_max; delay margin "
                   "near 80 ms, no oscillation at a 20 ms delay"),
    "lqr-paper": LawSpec("lqr", True, False,
                         "Controller 2, paper-like aggressive tuning: full-state LQR, R = 0.02; delay margin "
                         "below 20 ms, so at a 20 ms delay it falls into a +-u_max limit cycle near 12 Hz "
                         "(the oscillation the paper reports)"),
}


def _finite_json(obj: Any) -> Any:
    """Plain JSON types (inf → None) for the controller file."""
    if isinstance(obj, dict):
        return {str(k): _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite_json(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def design_controller(law: str, plant: DesignPlant, *, u_max: float, tau_max: float, rho: float = 1.0,
                      vehicle: dict[str, Any], inner: dict[str, Any]) -> ControllerFile:
    """Design, verify and package the controller ``law`` for ``plant`` (input Fyf in N, state ξ)."""
    spec = LAW_TABLE.get(law)
    if spec is None:
        raise InputError(f"unknown law {law!r} (known: {', '.join(LAW_TABLE)})")
    extra: dict[str, Any] = {"description": spec.description, "state_units": list(STATE_UNITS),
                             "gain_units": list(GAIN_UNITS), "sign_convention": "Fyf = K . xi"}
    gamma = kappa = solver = certificate = None
    law_rho: float | None = None
    if spec.performance is not None:
        plant = dataclasses.replace(plant, Cz=np.diag(spec.performance))
        extra["performance_output"] = {"Cz_diag": list(spec.performance), "state": list(STATE)}
    if spec.kind == "hinf":
        d = design_hinf(plant, tau_max=tau_max, u_max=u_max, rho=rho, output_feedback=not spec.needs_vy)
        K = d.K.ravel()
        gamma, kappa, solver, law_rho = d.gamma, d.kappa, d.solver, rho
        certificate = dict(d.certificate)
        certificate["X"] = d.X.tolist()
        certificate["ellipsoid"] = ellipsoid_extent(d.X, rho)
        extra["design"] = {"gamma_min": d.gamma_min, "gamma_state_feedback": d.gamma_state_feedback,
                           "backoff": d.gamma / d.gamma_min, "output_feedback": d.output_feedback,
                           "sdp_count": d.sdp_count}
    else:
        d = design_lqr(plant.A0, plant.B, u_max=u_max, R=LQR_R[law])
        K = d.K.ravel()
        extra["design"] = {"Q": list(BRYSON_STATE_WEIGHTS), "R": d.R, "input_scaling": "Fyf / u_max",
                           "model": "nominal (lambda = 0)"}
    verification = verify_gain(plant.A0, plant.B, plant.E, plant.F, K, tau_max=tau_max)
    if spec.must_verify and not verification["ok"]:
        raise DesignError(f"the {law} gain fails the independent verification: delay margin "
                          f"{verification['delay_margin_s']:.4g} s for tau_max = {tau_max:g} s, largest "
                          f"closed-loop real part {verification['max_pole_real']:.3g}")
    if not spec.needs_vy:
        K = np.array([0.0, K[1], K[2]])
    return ControllerFile(
        law=law, K=(float(K[0]), float(K[1]), float(K[2])), u_max=float(u_max), tau_max=float(tau_max),
        gamma=gamma, rho=law_rho, kappa=kappa, solver=solver, needs_vy=spec.needs_vy, inner=dict(inner),
        vehicle=dict(vehicle), certificate=_finite_json(certificate), verification=_finite_json(verification),
        raw=_finite_json({**extra, "state": list(STATE)}),
    )
