"""The codesign chain: worst-case loop delay → τ̄ → synthesis → check on the loop that runs → runs → verdict,
and network proposals, judged by the same check, when the bus does not certify the law."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from canhil.codesign import design, proposals
from canhil.codesign.network import LoopDelay, Network, loop_delay, loop_period
from canhil.codesign.runs import CERTIFIED, RunOutcome, Timeouts, run, timeouts, verdict
from canhil.control.design import BusRequirement
from canhil.control.law import ControllerFile
from canhil.errors import DesignError, InputError
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import ST, PlantSpec

SMALLEST_TAU_S = 0.01  # the bisection for the law's largest τ̄ starts here
LARGEST_TAU_S = 0.2  # and assumes no synthesis has a solution beyond this (checked)


@dataclass
class Judgement:
    """One network judged for the law: its worst case, τ̄, the design for τ̄ and its check on the loop."""

    delay: LoopDelay
    tau_s: float
    controller: ControllerFile | None = None
    check: design.LoopCheck | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.check is not None and self.check.ok


class Designer:
    """Designs ``law`` for a network's worst case and checks it; syntheses are cached by what they depend on
    (τ̄, the period the file is verified at, and the worst case it records)."""

    def __init__(self, law: str, safety: float, params: VehicleParams) -> None:
        self.law, self.safety, self.params = law, safety, params
        self._designs: dict[tuple[float, float, float], ControllerFile | str] = {}

    def tau(self, delay: LoopDelay) -> float:
        return self.safety * delay.with_hold_s

    def judge(self, net: Network, delay: LoopDelay | None = None) -> Judgement:
        delay = delay or loop_delay(net)
        out = Judgement(delay, self.tau(delay))
        if not delay.bounded:
            out.error = "the bus is overloaded: the loop delay has no bound"
            return out
        period = loop_period(delay.budget)
        key = (out.tau_s, period, delay.bound_s)
        if key not in self._designs:
            try:
                self._designs[key] = design.synthesise(
                    self.law, out.tau_s, self.params, period_s=period,
                    bus=BusRequirement(net.preset.name, delay.bound_s))
            except DesignError as exc:
                self._designs[key] = str(exc)
        made = self._designs[key]
        if isinstance(made, str):
            out.error = made
            return out
        out.controller = made
        out.check = design.check_loop(made, period_s=period, loop_delay_s=delay.bound_s,
                                      with_hold_s=delay.with_hold_s)
        if not out.check.ok:
            out.error = (f"the gain's real-loop margin {1e3 * out.check.real_margin_s:.2f} ms does not cover the "
                         f"worst-case loop delay + half a period ({1e3 * out.check.real_required_s:.2f} ms)")
        return out


@dataclass
class Codesign:
    network: Network
    law: str
    safety: float
    params: VehicleParams
    judgement: Judgement
    runs: list[RunOutcome] = field(default_factory=list)
    tau_limit_s: float | None = None  # the largest τ̄ the synthesis solves (searched only when it fails at τ̄)
    hopeless: str | None = None  # why no network change can help, when none can
    proposals: list[proposals.Proposal] = field(default_factory=list)
    plant: PlantSpec = ST  # the plant the manoeuvres run on (the design and its check are the single-track model's)

    @property
    def delay(self) -> LoopDelay:
        return self.judgement.delay

    @property
    def tau_s(self) -> float:
        return self.judgement.tau_s

    @property
    def controller(self) -> ControllerFile | None:
        return self.judgement.controller

    @property
    def check(self) -> design.LoopCheck | None:
        return self.judgement.check

    @property
    def design_error(self) -> str | None:
        return self.judgement.error

    @property
    def covered(self) -> bool:
        """The gain covers the network's worst case on the loop that runs (what the analysis can say)."""
        return self.judgement.ok

    @property
    def loop_closed(self) -> bool:
        return not any(r.faults for r in self.runs)

    @property
    def bound_held(self) -> bool:
        return all(r.within(self.delay.bound_s) for r in self.runs)

    @property
    def verdict(self) -> str:
        """The one verdict, which codesign.json, codesign.md and the exit status all give."""
        return verdict(self.covered, self.runs, self.delay.bound_s)

    @property
    def certified(self) -> bool:
        return self.verdict == CERTIFIED

    @property
    def late_messages(self) -> list[str]:
        """The bus's messages that can miss their own deadline (reported; the certificate is the loop's)."""
        return proposals.late_messages(self.network)

    @property
    def timeouts(self) -> Timeouts:
        """The ECUs' reception timeouts in the runs: they follow the sensor and command periods."""
        return timeouts(self.network)

    @property
    def decided_by(self) -> str:
        """What settled the verdict: the synthesis (no solution for τ̄) or the check on the loop that runs."""
        if self.check is None:
            return "synthesis" if self.delay.bounded else "response-time analysis"
        return self.check.decided_by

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
            "decided_by": self.decided_by,
            "late_messages": self.late_messages, "timeouts": self.timeouts._asdict(),
            "runs": [{"scenario": r.scenario, **r.metrics, "within_bound": r.within(self.delay.bound_s)}
                     for r in self.runs],
            "loop_closed": self.loop_closed, "bound_held": self.bound_held, "verdict": self.verdict,
            "tau_limit_s": self.tau_limit_s,
            "hopeless": self.hopeless, "proposals": [p.to_dict() for p in self.proposals],
            "plant": self.plant.text,
        }


def tau_limit(law: str, params: VehicleParams, infeasible_at: float) -> float | None:
    """The largest τ̄ the law's synthesis solves, below ``infeasible_at``; None if not even the smallest."""
    if not design.feasible(law, SMALLEST_TAU_S, params):
        return None
    below = min(infeasible_at, LARGEST_TAU_S)
    if design.feasible(law, below, params):
        raise DesignError(f"law {law!r} is feasible at tau = {below:g} s: the search assumes no law is")
    return design.largest_tau(law, params, above=SMALLEST_TAU_S, below=below)


def codesign(net: Network, *, law: str = design.DEFAULT_LAW, safety: float = design.DEFAULT_SAFETY,
             params: VehicleParams | None = None, manoeuvres: Sequence[str] = ("slc", "dlc"),
             duration_s: float | None = None, say: Callable[[str], None] = lambda _: None,
             plant: PlantSpec = ST) -> Codesign:
    """Design ``law`` for ``net``'s worst case and judge it on the loop that runs; propose network changes,
    judged the same way, when it is not certified."""
    if not (math.isfinite(safety) and safety >= 1):
        raise InputError(f"--safety must be at least 1 (the design covers the worst case), got {safety}")
    params = params or VehicleParams()
    scenarios = [get_manoeuvre(m) for m in manoeuvres]
    designer = Designer(law, safety, params)
    delay = loop_delay(net)
    say(delay.budget.describe())
    out = Codesign(net, law, safety, params, designer.judge(net, delay), plant=plant)
    c = out.check
    if c is not None:
        say(f"designed {law} for tau = {1e3 * out.tau_s:.2f} ms: real-loop margin {1e3 * c.real_margin_s:.2f} ms "
            f"against {1e3 * c.real_required_s:.2f} ms (AFI margin {1e3 * c.afi_margin_s:.1f} ms)")
    if out.covered:
        for scenario in scenarios:
            outcome = run(net, out.controller, scenario, params=params, duration_s=duration_s, plant=plant)
            out.runs.append(outcome)
            say(f"ran {scenario.name}: RMS yaw-rate error {outcome.metrics['rms_yaw_error_deg_s']:.3f} deg/s"
                + (f"; the loop did not close: {'; '.join(outcome.faults)}" if outcome.faults else ""))
        return out
    say(f"not certified: {out.design_error}")
    if not delay.bounded:
        out.hopeless = "the bus is overloaded"
        return out
    if c is None:  # the synthesis has no solution at τ̄: how far does it go?
        say(f"searching the largest tau the {law} synthesis solves")
        out.tau_limit_s = tau_limit(law, params, out.tau_s)
        if out.tau_limit_s is None:
            out.hopeless = f"the {law} synthesis has no solution even for tau = {1e3 * SMALLEST_TAU_S:g} ms"
            return out
        say(f"largest tau {1e3 * out.tau_limit_s:.1f} ms")
    say("searching network changes")
    search = proposals.Search(designer.judge, safety, out.tau_limit_s, None if c is None else c.real_margin_s)
    for p in proposals.propose(net, search):
        out.proposals.append(p)
        say(f"{p.kind}: {p.change}" + (f" (certified: {p.feasible})" if p.network is not None else ""))
    return out
