"""Audsley's optimal priority assignment (OPA) for CAN messages under the revised response-time analysis.

OPA assigns priorities from the lowest level up: each level goes to a message that meets its deadline there
with every still unassigned message above it. It is optimal (it finds a feasible order whenever one exists)
because a message's worst-case response time under Davis et al. (2007) depends only on *which* messages are
above it (interference) and below it (blocking), not on their order. Among the messages that fit a level, the
one lowest in the original order takes it, so the original order survives wherever the deadlines allow.

The analysis is :func:`canhil.bus.rta.analyze` itself, run on the candidate order; each message keeps its own
frame format (11 or 29 bits), so its transmission time is the same at every level.

An order becomes identifiers by keeping the identifiers of the longest run of messages whose original order
survived, and giving each other message a free identifier of its own format in the gap between its neighbours.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass

from canhil.bus.frame import arbitration_key
from canhil.bus.rta import MessageSpec, RtaReport, analyze
from canhil.errors import InputError

_STD_IDS = range(0x800)


@dataclass(frozen=True)
class Assignment:
    """A priority order (highest first), identifiers that realise it, and the analysis with those identifiers."""

    order: tuple[str, ...]
    ids: dict[str, tuple[int, bool]]  # message → (frame_id, extended)
    changed: dict[str, tuple[int, int]]  # message → (old id, new id), only those that moved
    report: RtaReport


def key(spec: MessageSpec) -> int:
    return arbitration_key(spec.frame_id, spec.extended)


def ranked(specs: Sequence[MessageSpec], order: Sequence[str]) -> list[MessageSpec]:
    """``specs`` with stand-in identifiers whose arbitration follows ``order`` (each keeps its format)."""
    by_name = {s.name: s for s in specs}
    return [by_name[n]._replace(frame_id=i << 18 if by_name[n].extended else i)
            for i, n in enumerate(order)]


def meets_deadlines(specs: Sequence[MessageSpec], order: Sequence[str], bitrate: int) -> bool:
    """True when every message meets its deadline with priorities in ``order`` (highest first)."""
    return analyze(ranked(specs, order), bitrate).schedulable


def optimal_order(specs: Sequence[MessageSpec], bitrate: int) -> tuple[str, ...] | None:
    """Audsley's assignment: a priority order (highest first) meeting every deadline, or None if none exists."""
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise InputError("message names must be distinct for a priority assignment")
    if len(specs) > len(_STD_IDS):
        raise InputError(f"{len(specs)} messages: more than a priority assignment can rank")
    unassigned = [s.name for s in sorted(specs, key=key)]  # original order, highest first
    below: list[str] = []  # assigned levels, highest first
    while unassigned:
        for name in reversed(unassigned):  # the lowest original priority that fits takes the level
            order = [n for n in unassigned if n != name] + [name] + below
            result = next(r for r in analyze(ranked(specs, order), bitrate).results if r.name == name)
            if result.schedulable:
                below.insert(0, name)
                unassigned.remove(name)
                break
        else:
            return None
    return tuple(below)


def _kept(specs: Sequence[MessageSpec], order: Sequence[str]) -> set[str]:
    """The longest subsequence of ``order`` whose original identifiers already arbitrate in that order."""
    keys = {s.name: key(s) for s in specs}
    tails: list[int] = []  # patience sorting: tails[k] = smallest key ending an increasing run of length k + 1
    tail_names: list[str] = []
    parent: dict[str, str | None] = {}
    for name in order:
        k = keys[name]
        i = bisect.bisect_left(tails, k)
        parent[name] = tail_names[i - 1] if i else None
        if i == len(tails):
            tails.append(k)
            tail_names.append(name)
        else:
            tails[i], tail_names[i] = k, name
    kept, node = set(), tail_names[-1] if tail_names else None
    while node is not None:
        kept.add(node)
        node = parent[node]
    return kept


def _free_id(extended: bool, original: int, lo: int, hi: int, used: set[int]) -> int | None:
    """The identifier of this format closest above ``lo`` in arbitration (key in (lo, hi)) not yet in use."""
    for base in _STD_IDS:
        can_id = base << 18 | (original & 0x3FFFF) if extended else base
        k = arbitration_key(can_id, extended)
        if lo < k < hi and k not in used:
            return can_id
    return None


def identifiers(specs: Sequence[MessageSpec], order: Sequence[str]) -> dict[str, tuple[int, bool]] | None:
    """Identifiers realising ``order``, moving as few messages as the longest kept run allows; None if a moved
    message finds no free identifier between its neighbours."""
    by_name = {s.name: s for s in specs}
    kept = _kept(specs, order)
    out: dict[str, tuple[int, bool]] = {}
    used = {key(by_name[n]) for n in kept}
    lo = -1
    for i, name in enumerate(order):
        s = by_name[name]
        if name in kept:
            out[name], lo = (s.frame_id, s.extended), key(s)
            continue
        hi = next((key(by_name[n]) for n in order[i + 1:] if n in kept), 1 << 32)
        can_id = _free_id(s.extended, s.frame_id, lo, hi, used)
        if can_id is None:
            return None
        out[name] = (can_id, s.extended)
        lo = arbitration_key(can_id, s.extended)
        used.add(lo)
    return out


def assign(specs: Sequence[MessageSpec], bitrate: int) -> Assignment | None:
    """Audsley's order realised as identifiers and re-analysed with them; None when no order is feasible."""
    order = optimal_order(specs, bitrate)
    if order is None:
        return None
    ids = identifiers(specs, order)
    if ids is None:
        return None
    moved = [s._replace(frame_id=ids[s.name][0]) for s in specs]
    changed = {s.name: (s.frame_id, ids[s.name][0]) for s in specs if ids[s.name][0] != s.frame_id}
    return Assignment(order, ids, changed, analyze(moved, bitrate))
