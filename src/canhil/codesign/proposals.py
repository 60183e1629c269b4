"""Network changes that make a law feasible, each computed and re-analysed, never guessed.

Given the largest delay bound τ̄_lim for which the law has a certified design, a network is good enough when
``safety × (worst-case loop delay + hold) ≤ τ̄_lim``. Four kinds of change are searched:

* **bit rate** — the lowest standard bit rate above the current one that is good enough;
* **controller period** — the longest period among standard ones below the current that is good enough
  (a shorter period shortens the hold, but adds command frames);
* **event-triggered control** — compute on each sensor frame's arrival: no sampling wait in the hold;
* **priorities** — Audsley's optimal assignment over every periodic message of the DBC: each keeps its own
  deadline, the sensor and command frames get deadlines that share what the law can tolerate, and the
  identifiers that realise the order are the proposal (see :mod:`canhil.codesign.priority`).

Every candidate is re-analysed with :func:`canhil.codesign.network.loop_delay` on the changed network (for
priorities, on a copy of the DBC with the new identifiers), then designed for its own τ̄ and checked on the loop.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

from canhil.codesign import priority
from canhil.codesign.network import LoopDelay, Network, loop_delay

STANDARD_BITRATES = (125_000, 250_000, 500_000, 1_000_000)
STANDARD_PERIODS_S = (0.05, 0.02, 0.01, 0.005, 0.002, 0.001)
COMMAND_SHARES = (1 / 3, 1 / 4, 2 / 5, 1 / 5, 9 / 20)  # of the frames' budget R_s + 2·R_c given to R_c


@dataclass
class Proposal:
    kind: str  # "bitrate", "controller_period", "event_triggered", "priorities"
    change: str  # what to change, in words
    network: Network | None  # None: nothing of this kind is good enough
    delay: LoopDelay | None = None
    tau_s: float | None = None
    details: dict[str, Any] = field(default_factory=dict)
    check: Any = None  # LoopCheck of the design for tau_s (filled by the flow)
    design_error: str | None = None

    @property
    def feasible(self) -> bool:
        return self.check is not None and self.check.ok

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "change": self.change, "found": self.network is not None,
                "loop_delay": None if self.delay is None else self.delay.to_dict(), "tau_s": self.tau_s,
                "feasible": self.feasible, "check": None if self.check is None else self.check.to_dict(),
                "design_error": self.design_error, **self.details}


def _good(net: Network, safety: float, tau_limit: float) -> tuple[LoopDelay, bool]:
    d = loop_delay(net)
    return d, d.bounded and safety * d.with_hold_s <= tau_limit


def _first(kind: str, candidates: list[tuple[str, Network]], safety: float, tau_limit: float,
           none: str) -> Proposal:
    for change, net in candidates:
        d, ok = _good(net, safety, tau_limit)
        if ok:
            return Proposal(kind, change, net, d, safety * d.with_hold_s)
    return Proposal(kind, none, None)


def by_bitrate(net: Network, safety: float, tau_limit: float) -> Proposal:
    now = net.preset.bitrate
    candidates = [(f"bit rate {b // 1000} kbit/s instead of {now // 1000} kbit/s",
                   net.replace(preset=net.preset.with_bitrate(b)))
                  for b in STANDARD_BITRATES if b > now]
    return _first("bitrate", candidates, safety, tau_limit, "no standard bit rate up to 1 Mbit/s is enough")


def by_controller_period(net: Network, safety: float, tau_limit: float) -> Proposal:
    now = loop_delay(net).budget.controller_period_s
    candidates = [(f"controller period {1e3 * p:g} ms instead of {1e3 * now:g} ms",
                   net.replace(controller_period_s=p)) for p in STANDARD_PERIODS_S if p < now - 1e-12]
    return _first("controller_period", candidates, safety, tau_limit,
                  "no standard controller period down to 1 ms is enough")


def by_event_trigger(net: Network, safety: float, tau_limit: float) -> Proposal:
    if net.event_triggered:
        return Proposal("event_triggered", "the controller is event-triggered already", None)
    return _first("event_triggered", [("event-triggered controller (computes on each sensor frame)",
                                       net.replace(event_triggered=True))], safety, tau_limit,
                  "event-triggered control is not enough")


def by_priorities(net: Network, safety: float, tau_limit: float) -> Proposal:
    """Audsley's assignment with deadlines for the control frames that fit τ̄_lim."""
    kind = "priorities"
    if net.event_triggered:
        return Proposal(kind, "priority assignment is searched for a periodic controller only", None)
    b = loop_delay(net).budget
    frames = Fraction(tau_limit / safety) - Fraction(b.task_wait_s) - Fraction(b.controller_period_s) \
        - Fraction(b.granularity_s)  # what R_s + 2·R_c may use (R_c counts in the delay and in the hold)
    if frames <= 0:
        return Proposal(kind, "the task periods alone exceed what the law tolerates: no priority order helps",
                        None)
    specs = net.specs()
    sensor, command = net.contract.sensors.name, net.contract.command.name
    for share in COMMAND_SHARES:
        d_c = frames * Fraction(share).limit_denominator(100)
        d_s = frames - 2 * d_c
        a = priority.assign(_with_deadlines(specs, {sensor: d_s, command: d_c}), net.preset.bitrate)
        if a is None:
            continue
        moved = net.with_ids({name: new for name, (_, new) in a.changed.items()})
        d, ok = _good(moved, safety, tau_limit)
        if ok:
            words = ", ".join(f"{n} 0x{old:X} -> 0x{new:X}" for n, (old, new) in a.changed.items())
            return Proposal(kind, f"new identifiers: {words}", moved, d, safety * d.with_hold_s,
                            {"order": list(a.order), "changed_ids": {n: list(v) for n, v in a.changed.items()},
                             "deadlines_s": {sensor: float(d_s), command: float(d_c)},
                             "all_schedulable": a.report.schedulable})
    return Proposal(kind, "no priority order meets the control frames' deadlines and every other message's",
                    None)


def _with_deadlines(specs: list[Any], deadlines: dict[str, Fraction]) -> list[Any]:
    return [dataclasses.replace(s, deadline_s=deadlines[s.name]) if s.name in deadlines else s for s in specs]


SEARCHES: tuple[Callable[[Network, float, float], Proposal], ...] = (
    by_bitrate, by_controller_period, by_event_trigger, by_priorities)


def propose(net: Network, safety: float, tau_limit: float) -> list[Proposal]:
    return [search(net, safety, tau_limit) for search in SEARCHES]
