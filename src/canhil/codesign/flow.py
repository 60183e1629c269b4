"""The codesign chain: worst-case loop delay → τ̄ → synthesis → check on the loop → runs → verdict, and
network proposals when the law has no certified design for the bus."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from canhil.codesign import design, proposals
from canhil.codesign.network import LoopDelay, Network, loop_delay
from canhil.codesign.runs import RunOutcome, run
from canhil.control.law import ControllerFile
from canhil.errors import DesignError, InputError
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.params import VehicleParams

SMALLEST_TAU_S = 0.01  # the bisection for the law's largest τ̄ starts here
LARGEST_TAU_S = 0.2  # and assumes no law is feasible beyond this (checked)
MEASURED_SLACK_S = 1e-6  # measured delays carry µs timestamps


@dataclass
class Codesign:
    network: Network
    law: str
    safety: float
    params: VehicleParams
    delay: LoopDelay
    tau_s: float
    controller: ControllerFile | None = None
    check: design.LoopCheck | None = None
    design_error: str | None = None
    runs: list[RunOutcome] = field(default_factory=list)
    tau_limit_s: float | None = None  # the law's largest feasible τ̄ (searched only when infeasible)
    proposals: list[proposals.Proposal] = field(default_factory=list)

    @property
    def certified(self) -> bool:
        return self.check is not None and self.check.ok

    @property
    def bound_held(self) -> bool:
        return all(not r.metrics["loop_delay_max_s"] > self.delay.bound_s + MEASURED_SLACK_S for r in self.runs)

    @property
    def verdict(self) -> str:
        if not self.certified:
            return "infeasible"
        return "certified" if self.bound_held else "bound violated"

    def to_dict(self) -> dict[str, Any]:
        cf = self.controller
        return {
            "network": {"name": self.network.preset.name, "bitrate": self.network.preset.bitrate,
                        "event_triggered": self.network.event_triggered, "dbc": self.network.dbc_path.name,
                        "preset": self.network.preset.to_dict()},
            "law": self.law, "safety": self.safety, "loop_delay": self.delay.to_dict(),
            "tau_s": self.tau_s if math.isfinite(self.tau_s) else None,
            "controller": None if cf is None else {"K": list(cf.K), "gamma": cf.gamma, "rho": cf.rho,
                                                   "tau_max": cf.tau_max, "u_max": cf.u_max},
            "check": None if self.check is None else self.check.to_dict(), "design_error": self.design_error,
            "runs": [{"scenario": r.scenario, **r.metrics} for r in self.runs],
            "bound_held": self.bound_held, "verdict": self.verdict, "tau_limit_s": self.tau_limit_s,
            "proposals": [p.to_dict() for p in self.proposals],
        }


def _design(law: str, delay: LoopDelay, safety: float,
            params: VehicleParams) -> tuple[ControllerFile | None, design.LoopCheck | None, str | None]:
    tau = safety * delay.with_hold_s
    if not delay.bounded:
        return None, None, "the bus is overloaded: the loop delay has no bound"
    try:
        cf = design.synthesise(law, tau, params)
    except DesignError as exc:
        return None, None, str(exc)
    budget = delay.budget
    check = design.verify_running_loop(cf, params, delay_s=delay.bound_s, hold_s=budget.hold_s)
    return cf, check, None if check.ok else "the gain fails the check on the loop that runs"


def tau_limit(law: str, params: VehicleParams, infeasible_at: float) -> float | None:
    """The largest τ̄ the law has a certified design for, below ``infeasible_at``; None if not even the smallest."""
    if not design.feasible(law, SMALLEST_TAU_S, params):
        return None
    below = min(infeasible_at, LARGEST_TAU_S)
    if design.feasible(law, below, params):
        raise DesignError(f"law {law!r} is feasible at tau = {below:g} s: the search assumes no law is")
    return design.largest_tau(law, params, above=SMALLEST_TAU_S, below=below)


def codesign(net: Network, *, law: str = design.DEFAULT_LAW, safety: float = design.DEFAULT_SAFETY,
             params: VehicleParams | None = None, manoeuvres: Sequence[str] = ("slc", "dlc"),
             duration_s: float | None = None, say: Callable[[str], None] = lambda _: None) -> Codesign:
    """Design ``law`` for ``net``'s worst case and judge it; propose network changes when it is infeasible."""
    if not (math.isfinite(safety) and safety >= 1):
        raise InputError(f"--safety must be at least 1 (the design covers the worst case), got {safety}")
    params = params or VehicleParams()
    scenarios = [get_manoeuvre(m) for m in manoeuvres]
    delay = loop_delay(net)
    say(delay.budget.describe())
    tau = safety * delay.with_hold_s
    out = Codesign(net, law, safety, params, delay, tau)
    out.controller, out.check, out.design_error = _design(law, delay, safety, params)
    if out.certified:
        say(f"designed {law} for tau = {1e3 * tau:.2f} ms: margin {1e3 * out.check.margin_s:.1f} ms")
        for scenario in scenarios:
            out.runs.append(run(net, out.controller, scenario, params=params, duration_s=duration_s))
            say(f"ran {scenario.name}: RMS yaw-rate error {out.runs[-1].metrics['rms_yaw_error_deg_s']:.3f} deg/s")
        return out
    say(f"no certified {law} design: {out.design_error}; searching the law's largest tau")
    out.tau_limit_s = tau_limit(law, params, tau if math.isfinite(tau) else LARGEST_TAU_S)
    if out.tau_limit_s is None:
        return out
    say(f"largest feasible tau {1e3 * out.tau_limit_s:.1f} ms; searching network changes")
    for p in proposals.propose(net, safety, out.tau_limit_s):
        if p.network is not None:
            cf, p.check, p.design_error = _design(law, p.delay, safety, params)
        out.proposals.append(p)
        say(f"{p.kind}: {p.change}" + (f" (feasible: {p.feasible})" if p.network is not None else ""))
    return out
