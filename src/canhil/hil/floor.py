"""The tracking floor of a manoeuvre (:mod:`canhil.paper.floor`), kept in the on-disk cache.

The floor is an optimal-control problem solved with cvxpy (one to three seconds, and cvxpy's own import): a test
suite that runs a controller on the same manoeuvre many times pays it once per machine, not once per run. The
entry is keyed by the manoeuvre, the vehicle parameters (its u_max among them) and the source of the code that
computes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata

from canhil.cache import cached, source_digest
from canhil.paper.floor import tracking_floor as _solve_floor
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.params import VehicleParams


@dataclass(frozen=True)
class Floor:
    """The best yaw-rate tracking any controller could reach on this manoeuvre with |Fyf| ≤ u_max: full preview
    of the whole manoeuvre, no delay, no sensor. A controller's error can only be above it."""

    rms_yaw_error_deg_s: float
    peak_yaw_error_deg_s: float
    u_max_n: float
    model: str


def tracking_floor(scenario: Manoeuvre, params: VehicleParams) -> Floor:
    """The floor of ``scenario`` on ``params`` (its ``u_max``), from the cache when computed before."""
    p = scenario.params_for(params)

    def solve() -> Floor:
        f = _solve_floor(scenario, params)
        return Floor(f.rms_deg_s, f.peak_deg_s, p.u_max, f.model)

    key = (repr(scenario), repr(p), source_digest("paper", "vehicle"), _version("cvxpy"), _version("clarabel"))
    return cached("tracking-floor", key, solve)


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "none"
