"""From a law name and a design plant to a verified controller file (what ``canhil synth`` writes).

Each law is a row of :data:`LAW_TABLE`; a design is accepted only if its gain passes the independent
verification, except the baseline kept on purpose to show the paper's oscillation (``lqr-paper``), whose file
records the failed verification. The verification has two parts:

* on the AFI design model (:mod:`canhil.control.verify`): Fyf as the input, a pure delay τ̄;
* on the loop that runs (:mod:`canhil.control.realloop`): inner force loop, actuator, the controller period's
  hold, the loop delay of the bus. A gain passes when its real-loop margin (the largest loop delay it stays
  stable at, min over λ) is at least the bus's worst-case loop delay plus half a controller period — the
  half period is an allowance for what a constant-delay analysis does not cover (the delay varies from frame
  to frame, and a sample can miss its task).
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
from canhil.control.realloop import RealLoop, verify_real_loop
from canhil.control.synthesis import design_hinf
from canhil.control.verify import ellipsoid_extent, verify_gain
from canhil.errors import DesignError, InputError

STATE_UNITS = ("m/s", "rad/s", "rad")
TRACKING_WEIGHTS = (0.5, 150.0, 900.0)  # Cz of hinf-tracking on [vy, r_err, int(r_err)]
GAIN_UNITS = ("N/(m/s)", "N/(rad/s)", "N/rad")


@dataclass(frozen=True)
class LawSpec:
    kind: str  # "hinf" or "lqr"
    needs_vy: bool
    must_verify: bool  # a failed verification is a DesignError
    description: str
    performance: tuple[float, float, float] | None = None  # H∞ output z = diag(·)·ξ; None: z = ξ (the paper)


@dataclass(frozen=True)
class BusRequirement:
    """The bus a design must be stable on: its worst-case loop delay (sampling → command in effect)."""

    name: str
    worst_case_loop_delay_s: float

    def required_s(self, period_s: float) -> float:
        return self.worst_case_loop_delay_s + period_s / 2


LAW_TABLE: dict[str, LawSpec] = {
    "hinf": LawSpec("hinf", False, True,
                    "Controller 1 as printed: robust H-infinity static output feedback on [r - r_d, "
                    "int(r - r_d)] (Theorem 2, two-step), z = xi, the minimum-gamma gain; delay tau_max, "
                    "saturation |Fyf| <= u_max, rear stiffness +-40 %. Robust but tracks loosely"),
    # Beyond the paper: z = ξ weighs vy (~0.5 m/s) far above the yaw-rate error (~0.03 rad/s), so Controller 1
    # tracks loosely (slow integral pole). An integral-weighted performance output makes the same LMIs trade
    # the disturbance gain for tracking. The weights are the heaviest of a search (benchmarks/tracking_weights.py)
    # whose real-loop margin still covers the `loaded` bus; heavier ones track better and ring on it.
    "hinf-tracking": LawSpec("hinf", False, True,
                             "Controller 1 for tracking: same corrected LMIs and structure as hinf, "
                             "integral-weighted performance output z = diag(Cz) [vy, r_err, int(r_err)], "
                             "the minimum-gamma gain; certified on the loop that runs for the loaded bus",
                             performance=TRACKING_WEIGHTS),
    "lqr": LawSpec("lqr", True, True,
                   "Controller 2, Bryson tuning: full-state LQR (needs vy), R = 1 on Fyf/u_max; delay margin "
                   "near 80 ms, no oscillation at a 20 ms delay"),
    "lqr-paper": LawSpec("lqr", True, False,
                         "Controller 2, paper-like aggressive tuning: full-state LQR, R = 0.02; delay margin "
                         "below 20 ms (real-loop margin near 10 ms), so on the loaded bus it falls into a +-u_max "
                         "limit cycle near 5 Hz (the oscillation the paper reports)"),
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


DEFAULT_TAU_MAX_S = 0.02
"""The delay bound τ̄ designs are made for unless told otherwise (the paper's 20 ms); once designed, the
controller file's ``tau_max`` is the one source of τ̄."""


def point_to_dict(point: Any) -> dict[str, Any]:
    """The certificate's decision variables (scaled plant), so that a reader can re-check the LMIs."""
    return {"X": point.X, "Qb": point.Qb, "S1": point.S1, "S2": point.S2, "S3": point.S3,
            "Y": dict(point.Y), "eps": dict(point.eps), "g": point.g}


def design_controller(law: str, plant: DesignPlant, *, u_max: float, tau_max: float, rho: float = 1.0,
                      vehicle: dict[str, Any], inner: dict[str, Any], bus: BusRequirement | None = None,
                      performance: tuple[float, float, float] | None = None,
                      enforce: bool = True) -> ControllerFile:
    """Design, verify and package the controller ``law`` for ``plant`` (input Fyf in N, state ξ).

    ``bus``: the network the real-loop margin must cover (None: the margin is reported, not judged, and the
    verification is the AFI one alone); ``performance`` overrides the law's Cz weights (the
    weight search uses it); ``enforce`` False returns a failed verification in the file instead of raising
    (an experiment that shows what an unverified gain does).
    """
    spec = LAW_TABLE.get(law)
    if spec is None:
        raise InputError(f"unknown law {law!r} (known: {', '.join(LAW_TABLE)})")
    extra: dict[str, Any] = {"description": spec.description, "state_units": list(STATE_UNITS),
                             "gain_units": list(GAIN_UNITS), "sign_convention": "Fyf = K . xi"}
    gamma = kappa = solver = certificate = None
    law_rho: float | None = None
    weights = performance if performance is not None else spec.performance
    if weights is not None:
        plant = dataclasses.replace(plant, Cz=np.diag(weights))
        extra["performance_output"] = {"Cz_diag": list(weights), "state": list(STATE)}
    if spec.kind == "hinf":
        d = design_hinf(plant, tau_max=tau_max, u_max=u_max, rho=rho, output_feedback=not spec.needs_vy)
        K = d.K.ravel()
        gamma, kappa, solver, law_rho = d.gamma, d.kappa, d.solver, rho
        certificate = dict(d.certificate)
        certificate["X"] = d.X.tolist()
        certificate["point"] = point_to_dict(d.point)
        certificate["kappa"] = d.kappa
        certificate["ellipsoid"] = ellipsoid_extent(d.X, rho)
        extra["design"] = {"gamma_min": d.gamma_min, "gamma_state_feedback": d.gamma_state_feedback,
                           "gain": "minimum gamma (no second SDP)", "output_feedback": d.output_feedback,
                           "sdp_count": d.sdp_count}
    else:
        d = design_lqr(plant.A0, plant.B, u_max=u_max, R=LQR_R[law])
        K = d.K.ravel()
        extra["design"] = {"Q": list(BRYSON_STATE_WEIGHTS), "R": d.R, "input_scaling": "Fyf / u_max",
                           "model": "nominal (lambda = 0)"}
    if not spec.needs_vy:
        K = np.array([0.0, K[1], K[2]])
    verification = verify_gain(plant.A0, plant.B, plant.E, plant.F, K, tau_max=tau_max)
    verification["afi_ok"] = verification["ok"]
    real = verify_real_loop(RealLoop.from_file(vehicle, inner, K))
    if bus is not None:
        required = bus.required_s(real["period_s"])
        real.update({"bus": bus.name, "worst_case_loop_delay_s": bus.worst_case_loop_delay_s,
                     "required_s": required, "ok": bool(real["loop_delay_margin_s"] >= required)})
    else:
        real.update({"bus": None, "worst_case_loop_delay_s": None, "required_s": None, "ok": None})
    verification["real_loop"] = real
    verification["ok"] = bool(verification["afi_ok"] and real["ok"] is not False)
    if enforce and spec.must_verify and not verification["ok"]:
        raise DesignError(f"the {law} gain fails the independent verification: AFI delay margin "
                          f"{verification['delay_margin_s']:.4g} s for tau_max = {tau_max:g} s; real-loop margin "
                          f"{1e3 * real['loop_delay_margin_s']:.1f} ms"
                          + ("" if bus is None else
                             f", bus {bus.name} needs {1e3 * real['required_s']:.1f} ms "
                             f"({1e3 * bus.worst_case_loop_delay_s:.1f} ms worst-case loop delay + half a period)"))
    return ControllerFile(
        law=law, K=(float(K[0]), float(K[1]), float(K[2])), u_max=float(u_max), tau_max=float(tau_max),
        gamma=gamma, rho=law_rho, kappa=kappa, solver=solver, needs_vy=spec.needs_vy, inner=dict(inner),
        vehicle=dict(vehicle), certificate=_finite_json(certificate), verification=_finite_json(verification),
        raw=_finite_json({**extra, "state": list(STATE)}),
    )
