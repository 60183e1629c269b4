"""Synthesis of a law for a delay bound, and its check on the loop that runs.

:func:`check_loop` is the one place that judges a gain against a network's worst case. It applies the criterion
``canhil sim`` and ``canhil run`` apply when they load a controller file: the **real-loop margin** (the largest
loop delay the linearised loop the ECUs run stays stable at, min over λ: plant with both axles, actuator lag,
law and inner force loop in discrete time at the controller period, the stale measurements and the hold; see
:mod:`canhil.control.realloop`) must be at least the bus's worst-case loop delay plus half a period. The AFI
margin (Fyf as the input, the whole loop delay + hold charged as a pure delay) is reported beside it, since
it is what the LMIs reason about, but it does not decide: it leaves out the inner loop and the actuator.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from typing import Any

from canhil.control.design import BusRequirement, design_controller
from canhil.control.inner import default_inner
from canhil.control.law import ControllerFile
from canhil.control.model import DesignPlant
from canhil.control.realloop import RealLoop, verify_real_loop
from canhil.errors import DesignError
from canhil.vehicle.afi import design_model
from canhil.vehicle.params import VehicleParams

DEFAULT_LAW = "hinf"
DEFAULT_SAFETY = 1.1
TAU_RESOLUTION_S = 0.002  # how finely the largest feasible τ̄ of a law is searched


def _plant(params: VehicleParams) -> DesignPlant:
    m = design_model(params)
    return DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca)


def synthesise(law: str, tau_s: float, params: VehicleParams, *, period_s: float | None = None,
               bus: BusRequirement | None = None) -> ControllerFile:
    """The law designed for delay bound ``tau_s`` (DesignError when the synthesis has no solution).

    ``period_s``: the controller period the file is for (its real-loop verification is made at it; default
    the inner loop's 10 ms). ``bus``: the worst case the file records its real-loop margin against. The file
    is returned whatever its verification says: :func:`check_loop` judges it.
    """
    if not (math.isfinite(tau_s) and tau_s > 0):
        raise DesignError(f"no design for an unbounded loop delay (tau = {tau_s})")
    inner = default_inner(params.cf)
    if period_s is not None:
        inner["period_s"] = period_s
    return design_controller(law, _plant(params), u_max=params.u_max, tau_max=tau_s, vehicle=params.to_dict(),
                             inner=inner, bus=bus, enforce=False)


@dataclass(frozen=True)
class LoopCheck:
    """A gain against the worst case it must cover: on the loop that runs (decides) and on the AFI model."""

    period_s: float  # the controller period the loop runs at
    real_margin_s: float  # real-loop (loop-delay) margin, min over λ
    real_required_s: float  # worst-case loop delay + half a period
    crossover_hz: float | None  # of the real loop at its margin, at the worst λ: how fast the loop is
    worst_lambda: float
    afi_margin_s: float  # AFI delay margin, min over λ
    afi_required_s: float  # worst-case loop delay + hold, charged as a pure delay

    @property
    def ok(self) -> bool:
        return self.real_margin_s >= self.real_required_s

    @property
    def afi_ok(self) -> bool:
        return self.afi_margin_s >= self.afi_required_s

    @property
    def decided_by(self) -> str:
        return "real loop"

    def to_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out.update({"ok": self.ok, "afi_ok": self.afi_ok, "decided_by": self.decided_by})
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


def real_loop_margin(cf: ControllerFile, period_s: float) -> dict[str, Any]:
    """The file's real-loop verification at ``period_s`` (recorded in the file when made at that period)."""
    recorded = cf.verification.get("real_loop") or {}
    if recorded.get("period_s") == period_s and recorded.get("loop_delay_margin_s") is not None:
        return recorded
    return _real_loop(tuple(cf.K), json.dumps(cf.inner, sort_keys=True), json.dumps(cf.vehicle, sort_keys=True),
                      period_s)


@functools.lru_cache(maxsize=256)
def _real_loop(K: tuple[float, ...], inner: str, vehicle: str, period_s: float) -> dict[str, Any]:
    """Cached by everything the loop depends on: a study asks for the same gain at the same period many times."""
    return verify_real_loop(RealLoop.from_file(json.loads(vehicle), json.loads(inner), K, period_s))


def check_loop(cf: ControllerFile, *, period_s: float, loop_delay_s: float, with_hold_s: float) -> LoopCheck:
    """Is the gain stable, on the loop that runs at ``period_s``, for every loop delay the network can cause?"""
    real = real_loop_margin(cf, period_s)
    margin = real["loop_delay_margin_s"]
    return LoopCheck(period_s=period_s, real_margin_s=math.inf if margin is None else float(margin),
                     real_required_s=BusRequirement("", loop_delay_s).required_s(period_s),
                     crossover_hz=real.get("crossover_hz"), worst_lambda=float(real["worst_lambda"]),
                     afi_margin_s=float(cf.delay_margin_s), afi_required_s=with_hold_s)


def feasible(law: str, tau_s: float, params: VehicleParams) -> bool:
    """Has the synthesis of ``law`` a solution at ``tau_s``?"""
    try:
        synthesise(law, tau_s, params)
    except DesignError:
        return False
    return True


def largest_tau(law: str, params: VehicleParams, *, above: float, below: float) -> float:
    """The largest τ̄ in [above, below) for which the law's synthesis has a solution (to TAU_RESOLUTION_S);
    ``above`` must be feasible, ``below`` not. Bisection: feasibility is monotone in τ̄ for these LMIs."""
    lo, hi = above, below
    while hi - lo > TAU_RESOLUTION_S:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible(law, mid, params) else (lo, mid)
    return lo

