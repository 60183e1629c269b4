"""Synthesis of a law for a delay bound, and its check on the loop that runs.

:func:`verify_running_loop` is the one place that judges a gain against the network's worst case. It uses the
independent verification of :mod:`canhil.control.verify` on the AFI loop, with the whole worst-case input delay
(loop delay plus hold) as a pure delay: the hold is charged as delay rather than modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from canhil.control.law import ControllerFile
from canhil.errors import DesignError
from canhil.vehicle.params import VehicleParams

DEFAULT_LAW = "hinf"
DEFAULT_SAFETY = 1.1
TAU_RESOLUTION_S = 0.002  # how finely the largest feasible τ̄ of a law is searched


def _plant(params: VehicleParams) -> Any:
    from canhil.control.model import DesignPlant
    from canhil.vehicle.afi import design_model

    m = design_model(params)
    return DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca)


def synthesise(law: str, tau_s: float, params: VehicleParams) -> ControllerFile:
    """The law designed for delay bound ``tau_s`` (DesignError when no certified design exists)."""
    from canhil.control.design import design_controller  # cvxpy: loaded only when a design is made
    from canhil.control.inner import default_inner

    if not (math.isfinite(tau_s) and tau_s > 0):
        raise DesignError(f"no design for an unbounded loop delay (tau = {tau_s})")
    return design_controller(law, _plant(params), u_max=params.u_max, tau_max=tau_s, vehicle=params.to_dict(),
                             inner=default_inner(params.cf))


@dataclass(frozen=True)
class LoopCheck:
    """The verified delay margin of a gain against the worst case it must cover."""

    model: str
    margin_s: float
    required_s: float
    crossover_hz: float | None  # at the nominal stiffness: how fast the loop is
    ok: bool

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "margin_s": self.margin_s, "required_s": self.required_s,
                "crossover_hz": self.crossover_hz, "ok": self.ok}


def verify_running_loop(cf: ControllerFile, params: VehicleParams, *, delay_s: float, hold_s: float) -> LoopCheck:
    """Does the gain stay stable for every delay the network can cause (for every rear stiffness λ)?"""
    import numpy as np

    from canhil.control.verify import verify_gain

    plant = _plant(params)
    required = delay_s + hold_s
    v = verify_gain(plant.A0, plant.B, plant.E, plant.F, np.asarray(cf.K), tau_max=required)
    nominal = min(v["per_lambda"], key=lambda r: abs(r["lambda"]))
    wc = nominal["crossover_rad_s"]
    return LoopCheck("AFI loop, hold charged as delay", float(v["delay_margin_s"]), required,
                     None if wc is None else wc / (2 * math.pi), bool(v["ok"]))


def feasible(law: str, tau_s: float, params: VehicleParams) -> bool:
    try:
        synthesise(law, tau_s, params)
    except DesignError:
        return False
    return True


def largest_tau(law: str, params: VehicleParams, *, above: float, below: float) -> float:
    """The largest τ̄ in [above, below) for which the law has a certified design (to TAU_RESOLUTION_S);
    ``above`` must be feasible, ``below`` not. Bisection: feasibility is monotone in τ̄ for these LMIs."""
    lo, hi = above, below
    while hi - lo > TAU_RESOLUTION_S:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible(law, mid, params) else (lo, mid)
    return lo
