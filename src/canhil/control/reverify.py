"""Re-verify a controller file at load: its gains against its certificate and its recorded verification.

A controller file is plain JSON, so a gain can be edited by hand and still parse. Before an ECU runs one, the
cheap parts of the design's checks are recomputed from the file's own content:

* H∞ files: the gain the LMI solution implies (K = Y_K·X⁻¹ on the scaled plant, back to newtons) must be the
  file's K, and every LMI must still hold at the recorded point (numpy only, no solver);
* LQR files: the Riccati solution for the recorded weights must give the file's K;
* every file: the AFI delay margin and the real-loop margin at the worst λ the file records are recomputed
  from K and must be the recorded ones.

A mismatch is an InputError naming the field. The caller passes the AFI model as matrices (control does not
import the vehicle model).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from canhil.control.law import ControllerFile
from canhil.control.lmi import LmiPoint, check_certificate
from canhil.control.lqr import design_lqr
from canhil.control.model import DesignPlant
from canhil.control.realloop import RealLoop
from canhil.control.verify import delay_margin
from canhil.errors import InputError

REL_TOL = 1e-4  # recomputed from the same numbers: anything beyond round-off is an edit


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None or math.isinf(a) or math.isinf(b):
        return (a is None or math.isinf(a)) == (b is None or math.isinf(b))
    return abs(a - b) <= REL_TOL * max(abs(a), abs(b), 1e-12)


def _gains_equal(K: Any, expected: Any, what: str) -> None:
    K, expected = np.ravel(np.asarray(K, dtype=float)), np.ravel(np.asarray(expected, dtype=float))
    scale = max(float(np.max(np.abs(expected))), 1e-9)
    if np.max(np.abs(K - expected)) > REL_TOL * scale:
        raise InputError(f"field 'K' = {[round(k, 3) for k in K]} does not match {what} "
                         f"({[round(k, 3) for k in expected]}): the gains were edited")


def _point(d: dict[str, Any]) -> LmiPoint:
    a = np.asarray
    return LmiPoint(a(d["X"], dtype=float), a(d["Qb"], dtype=float), a(d["S1"], dtype=float),
                    a(d["S2"], dtype=float), a(d["S3"], dtype=float),
                    {w: a(v, dtype=float) for w, v in d["Y"].items()}, {w: float(v) for w, v in d["eps"].items()},
                    float(d["g"]))


def _check_certificate(cf: ControllerFile, afi: DesignPlant) -> None:
    cert = cf.certificate or {}
    if "point" not in cert or cf.kappa is None or cf.rho is None:
        raise InputError("field 'certificate' lacks the LMI point: the file cannot be re-verified")
    weights = (cf.raw.get("performance_output") or {}).get("Cz_diag")
    plant = afi if weights is None else dataclasses.replace(afi, Cz=np.diag(weights))
    T = plant.output_scaling()
    ps = plant.scaled(cf.u_max).in_coordinates(T)
    try:
        point = _point(cert["point"])
        K_scaled = point.Y["K"] @ np.linalg.inv(point.X)
    except (KeyError, TypeError, ValueError, np.linalg.LinAlgError) as exc:
        raise InputError(f"field 'certificate.point' is malformed: {exc}") from None
    _gains_equal(cf.K, (K_scaled @ np.linalg.inv(T)) * cf.u_max, "the gain of its LMI certificate")
    if not check_certificate(ps, point, kappa=cf.kappa, tau=cf.tau_max, rho=cf.rho)["ok"]:
        raise InputError("field 'certificate': the LMIs do not hold at the recorded point")


def _check_lqr(cf: ControllerFile, afi: DesignPlant) -> None:
    design = cf.raw.get("design") or {}
    try:
        R, Q = float(design["R"]), tuple(float(q) for q in design["Q"])
    except (KeyError, TypeError, ValueError):
        raise InputError("field 'design' lacks the LQR weights Q and R: the file cannot be re-verified") from None
    _gains_equal(cf.K, design_lqr(afi.A0, afi.B, u_max=cf.u_max, R=R, Q=Q).K, "the LQR design of its weights")


def reverify(cf: ControllerFile, afi: DesignPlant) -> dict[str, Any]:
    """Raise InputError naming the field if ``cf`` is not what its design and verification say; else return
    the recomputed numbers."""
    if cf.gamma is not None:
        _check_certificate(cf, afi)
    else:
        _check_lqr(cf, afi)
    ver = cf.verification
    real = ver.get("real_loop")
    if not isinstance(real, dict) or "worst_lambda" not in real or "loop_delay_margin_s" not in real:
        raise InputError("field 'verification.real_loop' is missing: the file was not verified on the loop that "
                         "runs (design it again with canhil synth)")
    lam = float(real["worst_lambda"])
    K = np.array([cf.K])
    recorded = next((r for r in ver.get("per_lambda", []) if abs(r.get("lambda", math.nan) - lam) < 1e-9), None)
    if recorded is None:
        raise InputError(f"field 'verification.per_lambda' has no row for lambda = {lam:g}")
    afi_margin = delay_margin(afi.A(lam), afi.B, K)["delay_margin_s"]
    if not _close(afi_margin, recorded["delay_margin_s"]):
        raise InputError(f"field 'verification.per_lambda' records an AFI delay margin of "
                         f"{recorded['delay_margin_s']!r} s at lambda = {lam:g}, the gains give {afi_margin:.6g} s")
    loop = RealLoop.from_file(cf.vehicle, cf.inner, cf.K, real.get("period_s"))
    fresh = loop.margin(lam)["loop_delay_margin_s"]
    if not _close(fresh, real["loop_delay_margin_s"]):
        raise InputError(f"field 'verification.real_loop.loop_delay_margin_s' = {real['loop_delay_margin_s']!r} s, "
                         f"the gains give {fresh:.6g} s")
    return {"afi_delay_margin_s": afi_margin, "real_loop_margin_s": fresh, "lambda": lam}
