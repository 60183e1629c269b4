"""Network changes that certify a law, each computed, re-analysed and judged, never guessed.

A changed network is judged as the bus itself was (:meth:`canhil.codesign.flow.Designer.judge`): its
worst-case loop delay by the response-time analysis, the law designed for its τ̄, the gain checked on the loop
that runs (real-loop margin ≥ worst-case loop delay + half a period). Four kinds of change are searched, each
taking the first candidate that is certified:

* **bit rate** — the standard bit rates above the current one, lowest first;
* **controller period** — the standard periods below the current one, longest first (a shorter period shortens
  the hold, but adds command frames);
* **event-triggered control** — compute on each sensor frame's arrival: no sampling wait;
* **priorities** — Audsley's optimal assignment over every periodic message of the bus: each keeps its own
  deadline (the DBC's ``GenMsgDeadline``, else its period, as :func:`canhil.bus.rta.analyze` defines it), the
  sensor and command frames get deadlines that share what the law can tolerate — never later than their own —
  and the identifiers that realise the order are the proposal (see :mod:`canhil.codesign.priority`). When no
  order lets every message meet its own deadline, the proposal says so.

A candidate is offered only if every message of its bus meets its deadline (:func:`schedulable`: a network
change that certifies the loop by making another frame late is no answer). A candidate whose τ̄ is above the
largest τ̄ the synthesis solves (when that is known) is skipped unjudged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TYPE_CHECKING, Any

from canhil.bus.rta import MessageSpec, analyze, specs_from_database
from canhil.codesign import priority
from canhil.codesign.network import LoopDelay, Network, loop_delay

if TYPE_CHECKING:  # flow imports this module to search; the judgement type is only named here
    from canhil.codesign.design import LoopCheck
    from canhil.codesign.flow import Judgement

STANDARD_BITRATES = (125_000, 250_000, 500_000, 1_000_000)
STANDARD_PERIODS_S = (0.05, 0.02, 0.01, 0.005, 0.002, 0.001)
COMMAND_SHARES = (1 / 2, 1 / 3, 2 / 3, 1 / 4, 1 / 5)  # of the frames' budget R_s + R_c given to R_c


@dataclass(frozen=True)
class Search:
    """What the searches share: the judge of a network, and what bounds a good one."""

    judge: Callable[[Network], Judgement]
    safety: float
    tau_limit_s: float | None  # the largest τ̄ the synthesis solves (None: not searched)
    real_margin_s: float | None  # the real-loop margin of the gain designed for the bus now (None: no gain)

    def obstacle(self, net: Network) -> str | None:
        """Why ``net`` is not worth judging (None: it is): a message would miss its deadline, or the synthesis
        cannot solve its τ̄."""
        d = loop_delay(net)
        if not d.bounded:
            return "the bus is overloaded"
        late = late_messages(net)
        if late:
            return f"{', '.join(late)} would miss {'its deadline' if len(late) == 1 else 'their deadlines'}"
        if self.tau_limit_s is not None and self.safety * d.with_hold_s > self.tau_limit_s:
            return f"tau {1e3 * self.safety * d.with_hold_s:.1f} ms is beyond what the synthesis solves"
        return None


def deadlined(net: Network, tighter: dict[str, Fraction] | None = None) -> list[MessageSpec]:
    """The bus's periodic messages as the analysis sees them, each with its own deadline (the DBC's
    ``GenMsgDeadline`` where it has one, else its period), and ``tighter`` ones for some (never later)."""
    own = {s.name: s.deadline_s for s in specs_from_database(net.db) if s.deadline_s is not None}
    out = []
    for s in net.specs():
        deadline = own.get(s.name, s.period_s)
        if tighter and s.name in tighter:
            deadline = min(Fraction(deadline), tighter[s.name])
        out.append(s._replace(deadline_s=deadline))
    return out


def late_messages(net: Network) -> list[str]:
    """The messages of ``net``'s bus that can miss their own deadline (as ``canhil bus analyze`` judges it; a
    bound it cannot prove counts as missed)."""
    report = analyze(deadlined(net), net.preset.bitrate, net.preset.data_bitrate)
    return [r.name for r in report.results if r.schedulable is not True]


def schedulable(net: Network) -> bool:
    return not late_messages(net)


@dataclass
class Proposal:
    kind: str  # "bitrate", "controller_period", "event_triggered", "priorities"
    change: str  # what to change, in words
    network: Network | None  # None: nothing of this kind is certified
    judgement: Judgement | None = None  # of the changed network
    details: dict[str, Any] = field(default_factory=dict)
    tried: int = 0  # candidates judged
    skipped: dict[str, str] = field(default_factory=dict)  # candidate → why it was not judged

    @property
    def feasible(self) -> bool:
        return self.judgement is not None and self.judgement.ok

    @property
    def delay(self) -> LoopDelay | None:
        return None if self.judgement is None else self.judgement.delay

    @property
    def check(self) -> LoopCheck | None:
        return None if self.judgement is None else self.judgement.check

    def to_dict(self) -> dict[str, Any]:
        j = self.judgement
        return {"kind": self.kind, "change": self.change, "found": self.network is not None, "tried": self.tried,
                "loop_delay": None if j is None else j.delay.to_dict(), "tau_s": None if j is None else j.tau_s,
                "feasible": self.feasible, "check": None if j is None or j.check is None else j.check.to_dict(),
                "design_error": None if j is None else j.error, "skipped": self.skipped, **self.details}


def _first(kind: str, candidates: list[tuple[str, Network]], search: Search, none: str) -> Proposal:
    tried = 0
    skipped = {}
    for change, net in candidates:
        obstacle = search.obstacle(net)
        if obstacle is not None:
            skipped[change] = obstacle
            continue
        tried += 1
        j = search.judge(net)
        if j.ok:
            return Proposal(kind, change, net, j, tried=tried, skipped=skipped)
    return Proposal(kind, none, None, tried=tried, skipped=skipped)


def by_bitrate(net: Network, search: Search) -> Proposal:
    now = net.preset.bitrate
    candidates = [(f"bit rate {b // 1000} kbit/s instead of {now // 1000} kbit/s",
                   net.replace(preset=net.preset.with_bitrate(b)))
                  for b in STANDARD_BITRATES if b > now]
    return _first("bitrate", candidates, search, "no standard bit rate up to 1 Mbit/s is enough")


def by_controller_period(net: Network, search: Search) -> Proposal:
    now = loop_delay(net).budget.controller_period_s
    candidates = [(f"controller period {1e3 * p:g} ms instead of {1e3 * now:g} ms",
                   net.replace(controller_period_s=p)) for p in STANDARD_PERIODS_S if p < now - 1e-12]
    return _first("controller_period", candidates, search, "no standard controller period down to 1 ms is enough")


def by_event_trigger(net: Network, search: Search) -> Proposal:
    if net.event_triggered:
        return Proposal("event_triggered", "the controller is event-triggered already", None)
    return _first("event_triggered", [("event-triggered controller (computes on each sensor frame)",
                                       net.replace(event_triggered=True))], search,
                  "event-triggered control is not enough")


def frames_budget(net: Network, search: Search, command_share: float) -> Fraction | None:
    """What R_s + R_c may add up to for the law, with R_c = ``command_share`` of it (None: nothing).

    Two bounds, the tighter counts: the synthesis solves τ̄ = safety·(R_s + task + R_c + bits + T + R_c) only up
    to its limit, and the gain designed now stays stable on the loop that runs up to its real-loop margin
    ≥ R_s + task + R_c + bits + T/2 (a new τ̄ gives a new gain: the judge checks it again)."""
    b = loop_delay(net).budget
    fixed = Fraction(b.task_wait_s) + Fraction(b.granularity_s)
    bounds = []
    if search.tau_limit_s is not None:  # R_s + 2 R_c = (1 + share)(R_s + R_c)
        room = Fraction(search.tau_limit_s / search.safety) - fixed - Fraction(b.controller_period_s)
        bounds.append(room / (1 + Fraction(command_share).limit_denominator(100)))
    if search.real_margin_s is not None and math.isfinite(search.real_margin_s):
        bounds.append(Fraction(search.real_margin_s) - fixed - Fraction(b.controller_period_s) / 2)
    if not bounds:
        return None
    frames = min(bounds)
    return frames if frames > 0 else None


def by_priorities(net: Network, search: Search) -> Proposal:
    """Audsley's assignment over every message of the bus, with deadlines for the control frames that fit what
    the law tolerates; offered only when every message meets its own deadline with the new identifiers."""
    kind = "priorities"
    if net.event_triggered:
        return Proposal(kind, "priority assignment is searched for a periodic controller only", None)
    bitrate = net.preset.bitrate
    if priority.optimal_order(deadlined(net), bitrate) is None:
        return Proposal(kind, "no priority order lets every message of the bus meet its deadline", None)
    sensor, command = net.contract.sensors.name, net.contract.command.name
    tried = 0
    budgets = 0
    seen: set[tuple[Fraction, Fraction]] = set()
    skipped: dict[str, str] = {}
    for share in COMMAND_SHARES:
        frames = frames_budget(net, search, share)
        if frames is None:
            continue
        budgets += 1
        d_c = frames * Fraction(share).limit_denominator(100)
        specs = deadlined(net, {sensor: frames - d_c, command: d_c})
        deadlines = {s.name: Fraction(s.deadline_s) for s in specs if s.name in (sensor, command)}
        if (deadlines[sensor], deadlines[command]) in seen:
            continue  # both capped at the frames' own deadlines: the same search again
        seen.add((deadlines[sensor], deadlines[command]))
        a = priority.assign(specs, bitrate)
        if a is None:
            continue
        moved = net.with_ids({name: new for name, (_, new) in a.changed.items()})
        obstacle = search.obstacle(moved)
        if obstacle is not None:
            skipped[", ".join(f"{n} 0x{new:X}" for n, (_, new) in a.changed.items())] = obstacle
            continue
        tried += 1
        j = search.judge(moved)
        if j.ok:
            words = ", ".join(f"{n} 0x{old:X} -> 0x{new:X}" for n, (old, new) in a.changed.items())
            return Proposal(kind, f"new identifiers: {words}", moved, j,
                            {"order": list(a.order), "changed_ids": {n: list(v) for n, v in a.changed.items()},
                             "deadlines_s": {n: float(d) for n, d in deadlines.items()},
                             "all_schedulable": schedulable(moved)}, tried=tried, skipped=skipped)
    if not budgets:
        return Proposal(kind, "the task periods alone exceed what the law tolerates: no priority order helps",
                        None)
    return Proposal(kind, "no priority order meets the deadlines the law needs of the control frames and every "
                    "other message's", None, tried=tried, skipped=skipped)


SEARCHES: tuple[Callable[[Network, Search], Proposal], ...] = (
    by_bitrate, by_controller_period, by_event_trigger, by_priorities)


def propose(net: Network, search: Search) -> list[Proposal]:
    return [s(net, search) for s in SEARCHES]
