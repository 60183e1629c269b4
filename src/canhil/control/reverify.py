"""Re-verify a controller file at load: its gains against its certificate and its recorded verification.

A controller file is plain JSON, so a gain can be edited by hand and still parse. Before an ECU runs one, the
cheap parts of the design's checks are recomputed from the file's own content:

* H∞ files: the gain the LMI solution implies (K = Y_K·X⁻¹ on the scaled plant, back to newtons) must be the
  file's K, and every LMI must still hold at the recorded point;
* every file: at the worst λ the file records, the real-loop margin must be a stability boundary of the loop
  with the file's K (stable just below it, not just above) at the recorded crossover frequency.

numpy only, a handful of small eigenvalue problems: an ECU starts in milliseconds, also under emulation (the
full scan over λ and delay, the AFI margins and the Riccati redesign are the design's job, and the tests
re-run them). A mismatch is an InputError naming the field. The caller passes the AFI model as matrices
(control does not import the vehicle model).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from canhil.control.law import ControllerFile
from canhil.control.lmi import LmiPoint, check_certificate
from canhil.control.model import DesignPlant
from canhil.control.realloop import RealLoop
from canhil.errors import InputError

REL_TOL = 1e-4  # recomputed from the same numbers: anything beyond round-off is an edit
BOUNDARY = 1e-3  # the recorded margin must separate stable (−0.1 %) from unstable (+0.1 %)


def _gains_equal(K: Any, expected: Any, what: str) -> None:
    K, expected = np.ravel(np.asarray(K, dtype=float)), np.ravel(np.asarray(expected, dtype=float))
    scale = max(float(np.max(np.abs(expected))), 1e-9)
    if np.max(np.abs(K - expected)) > REL_TOL * scale:
        raise InputError(f"field 'K' = {_gains(K)} does not match {what} ({_gains(expected)}): the gains were "
                         "edited")


def _gains(K: Any) -> str:
    """Gains as a user reads them: "[0.0, -25944.958, -4356.451]", not numpy's "np.float64(...)" reprs."""
    return str([round(float(k), 3) for k in K])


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


def reverify(cf: ControllerFile, afi: DesignPlant) -> dict[str, Any]:
    """Raise InputError naming the field if ``cf`` is not what its design and verification say; else return
    the spectral radii that bracket its real-loop margin."""
    if cf.gamma is not None:
        _check_certificate(cf, afi)
    real = cf.verification.get("real_loop")
    if not isinstance(real, dict) or "worst_lambda" not in real or "loop_delay_margin_s" not in real:
        raise InputError("field 'verification.real_loop' is missing: the file was not verified on the loop that "
                         "runs (design it again with canhil synth)")
    lam, tau = float(real["worst_lambda"]), real["loop_delay_margin_s"]
    loop = RealLoop.from_file(cf.vehicle, cf.inner, cf.K, real.get("period_s"))
    what = f"fields 'K' and 'verification.real_loop.loop_delay_margin_s' = {tau!r} s disagree"
    if tau is None or tau <= 0:  # no finite margin recorded: stable at any delay, or unstable at none
        if (loop.spectral_radius(lam, 0.0)[0] < 1.0) != (tau is None):
            raise InputError(f"{what}: the loop's stability without delay says otherwise")
        return {"lambda": lam}
    below, _ = loop.spectral_radius(lam, tau * (1 - BOUNDARY))
    above, z = loop.spectral_radius(lam, tau * (1 + BOUNDARY))
    freq = abs(math.atan2(z.imag, z.real)) / (2 * math.pi * loop.period_s)
    recorded = real.get("crossover_hz")
    if not below < 1.0 <= above or (recorded is not None and abs(freq - recorded) > 0.02 * recorded):
        raise InputError(f"{what}: the gains do not go unstable there (spectral radius {below:.4f} just below, "
                         f"{above:.4f} just above, at {freq:.2f} Hz): edited by hand?")
    return {"lambda": lam, "radius_below": below, "radius_above": above, "crossover_hz": freq}
