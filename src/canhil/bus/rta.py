"""Worst-case response times of periodic and sporadic CAN messages: the revised analysis of Davis, Burns,
Bril and Lukkien (2007), with queuing jitter. Messages without a rate still block higher-priority ones.

Every node is assumed to offer its highest-priority pending frame (priority-ordered transmit queues) and there
are no errors. For message m (period T, jitter J, worst-case transmission time C, bit time τ):

    B_m    = max C_k over lower-priority k
    t_m    = B_m + Σ_{k ∈ hep(m)} ⌈(t_m + J_k)/T_k⌉·C_k          (level-m busy period, from t = C_m)
    Q_m    = ⌈(t_m + J_m)/T_m⌉
    w_m(q) = B_m + q·C_m + Σ_{k ∈ hp(m)} ⌈(w_m(q) + J_k + τ)/T_k⌉·C_k
    R_m    = max_{q < Q_m} J_m + w_m(q) − q·T_m + C_m

R is counted from the nominal queuing instant. A CAN FD message's C is its worst-case bus time with the data
phase at the data bit rate (:func:`canhil.bus.canfd.worst_phase_bits`), counted in arbitration bit times.
All arithmetic is exact (bit times as Fractions), so the published examples come out to the bit. With total
utilisation ≥ 1 the busy periods are unbounded: the report says so and gives no response times instead of
iterating for ever.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import NamedTuple

from canhil.bus import canfd
from canhil.bus.frame import arbitration_key, worst_bits_for
from canhil.bus.units import BitTime, check_bitrate, exact
from canhil.errors import BusError, InputError

Seconds = Fraction | float | int
DEADLINE_ATTRIBUTES = ("GenMsgDeadline", "GenMsgDeadlineTime")  # ms; used when a DBC defines one
_MAX_ITERATIONS = 1_000_000


PERIODIC, SPORADIC, BLOCKING = "periodic", "sporadic", "blocking"  # how a message is analysed
MIN_INTERVAL_ATTRIBUTE = "GenMsgMinimumInterval"  # ms between two frames of an event-driven message


class MessageSpec(NamedTuple):
    """A message as the analysis sees it; ``deadline_s=None`` means deadline = period.

    ``period_s`` is the cycle time of a periodic message or the minimum inter-arrival time of a sporadic one
    (the analysis treats both alike); ``None`` for a message with neither: it is analysed as ``blocking``
    only, i.e. it can delay higher-priority frames by one frame but its own rate is unknown, so neither its
    response time nor its interference on lower-priority messages can be bounded. ``dlc`` is the number of
    data bytes (0..8; for CAN FD one of 0..8, 12, 16, 20, 24, 32, 48, 64). A NamedTuple like the results (not
    a dataclass): as immutable, and next to nothing to create when ``canhil sim`` starts.
    """

    name: str
    frame_id: int
    extended: bool
    dlc: int
    period_s: Seconds | None
    deadline_s: Seconds | None = None
    jitter_s: Seconds = 0.0
    fd: bool = False
    brs: bool = True
    kind: str = PERIODIC


class RtaResult(NamedTuple):
    """One message's analysis; times are exact Fractions of a second (None where unbounded)."""

    name: str
    frame_id: int
    extended: bool
    dlc: int
    cycle_ms: Fraction
    worst_bits: BitTime  # in arbitration bit times (a Fraction for CAN FD with BRS)
    blocking_s: Fraction
    busy_period_s: Fraction | None
    instances: int | None
    wcrt_s: Fraction | None
    deadline_s: Fraction
    schedulable: bool | None  # None: the WCRT is only a lower bound (see assumes_no_interference_from)
    kind: str = PERIODIC
    assumes_no_interference_from: tuple[str, ...] = ()  # higher-priority messages analysed as blocking only


class RtaReport(NamedTuple):
    """The analysis of a whole bus: each message's result, the utilisation and the bus's verdict."""

    results: list[RtaResult]  # periodic and sporadic messages, highest priority first
    utilization: Fraction
    schedulable: bool | None  # None: no deadline is missed, but some bound rests on blocking-only messages
    bitrate: int
    blocking_only: tuple[str, ...] = ()  # messages without a rate: only their blocking is counted

    @property
    def bounded(self) -> bool:
        """False when utilisation ≥ 1: no busy period ends, so no response time is finite."""
        return self.utilization < 1


def analyze(specs: list[MessageSpec], bitrate: int, data_bitrate: int | None = None) -> RtaReport:
    """Worst-case response time of every periodic and sporadic message; an empty list gives an empty,
    schedulable report.

    Blocking-only messages (``period_s=None``) count in the blocking term B of every higher-priority message.
    A message with a blocking-only message above it gets the response time without that message's
    interference, which is then a lower bound: ``schedulable`` is None unless even that misses the deadline.
    ``data_bitrate`` is the CAN FD data-phase bit rate (needed once a message is CAN FD with BRS).
    """
    check_bitrate(bitrate)
    if data_bitrate is not None:
        check_bitrate(data_bitrate)
    msgs = sorted((_Msg.of(s, bitrate, data_bitrate) for s in specs), key=lambda m: m.key)
    for a, b in zip(msgs, msgs[1:], strict=False):
        if a.key == b.key:
            raise BusError(f"messages {a.spec.name!r} and {b.spec.name!r} share an arbitration ID")
    utilization = sum((m.c / m.t for m in msgs if m.t is not None), Fraction(0))
    bounded = utilization < 1
    to_s = Fraction(1, bitrate)
    results = []
    for i, m in enumerate(msgs):
        if m.t is None:
            continue
        blocking = max((k.c for k in msgs[i + 1 :]), default=0)
        higher = [k for k in msgs[:i] if k.t is not None]
        unknown = tuple(k.spec.name for k in msgs[:i] if k.t is None)
        busy = instances = wcrt = None
        if bounded:
            busy, instances, wcrt = _response(m, higher, blocking)
        meets = wcrt is not None and wcrt <= m.d
        spec = m.spec
        results.append(
            RtaResult(
                name=spec.name,
                frame_id=spec.frame_id,
                extended=spec.extended,
                dlc=spec.dlc,
                cycle_ms=m.t * to_s * 1000,
                worst_bits=m.c,
                blocking_s=blocking * to_s,
                busy_period_s=None if busy is None else busy * to_s,
                instances=instances,
                wcrt_s=None if wcrt is None else wcrt * to_s,
                deadline_s=m.d * to_s,
                schedulable=None if meets and unknown else meets,
                kind=spec.kind,
                assumes_no_interference_from=unknown,
            )
        )
    verdicts = [r.schedulable for r in results]
    schedulable = False if False in verdicts else None if None in verdicts else True
    blocking_only = tuple(m.spec.name for m in msgs if m.t is None)
    return RtaReport(results, utilization, schedulable, bitrate, blocking_only)


class _Msg(NamedTuple):
    """A message in bit-time units: C (worst bits), T, D, J, and its arbitration key (priority).

    A NamedTuple, like the results: a dataclass costs every start that imports this module (every ``canhil
    sim`` and ``bus``) generating its methods."""

    spec: MessageSpec
    key: int
    c: BitTime
    t: Fraction | None  # None: blocking only
    d: Fraction | None
    j: Fraction

    @staticmethod
    def of(spec: MessageSpec, bitrate: int, data_bitrate: int | None = None) -> _Msg:
        where = f"message {spec.name!r}"
        if spec.fd:
            if spec.dlc not in canfd.FD_LENGTHS:
                raise InputError(f"{where}: {spec.dlc} data bytes is not a CAN FD length")
            if spec.brs and data_bitrate is None:
                raise InputError(f"{where}: CAN FD with BRS needs the data bit rate")
            c = canfd.duration(canfd.worst_phase_bits(spec.extended, spec.dlc, spec.brs), bitrate, data_bitrate)
        elif not 0 <= spec.dlc <= 8:
            raise InputError(f"{where}: dlc {spec.dlc} is not 0..8 (classical CAN)")
        else:
            c = worst_bits_for(spec.extended, spec.dlc)
        jitter = exact(spec.jitter_s, f"{where} jitter")
        key = arbitration_key(spec.frame_id, spec.extended)
        if spec.period_s is None:
            return _Msg(spec, key, c, None, None, jitter * bitrate)
        period = exact(spec.period_s, f"{where} period")
        deadline = period if spec.deadline_s is None else exact(spec.deadline_s, f"{where} deadline")
        if period <= 0 or deadline <= 0 or jitter < 0:
            raise InputError(f"{where}: period and deadline must be > 0 and jitter >= 0")
        return _Msg(spec, key, c, period * bitrate, deadline * bitrate, jitter * bitrate)


def _fixpoint(start: Fraction, step, what: str) -> Fraction:
    value = start
    for _ in range(_MAX_ITERATIONS):
        nxt = step(value)
        if nxt == value:
            return value
        value = nxt
    raise BusError(f"{what} did not converge in {_MAX_ITERATIONS} iterations")  # utilisation just below 1


def _response(m: _Msg, higher: list[_Msg], blocking: BitTime) -> tuple[Fraction, int, Fraction]:
    """(busy period, instances, worst-case response time) in bit times."""
    hep = [*higher, m]
    busy = _fixpoint(
        Fraction(m.c),
        lambda t: blocking + sum(math.ceil((t + k.j) / k.t) * k.c for k in hep),
        f"busy period of {m.spec.name!r}",
    )
    instances = math.ceil((busy + m.j) / m.t)
    worst = Fraction(0)
    for q in range(instances):
        w = _fixpoint(
            Fraction(blocking + q * m.c),
            lambda w, q=q: blocking + q * m.c + sum(math.ceil((w + k.j + 1) / k.t) * k.c for k in higher),
            f"queuing delay of {m.spec.name!r}",
        )
        worst = max(worst, m.j + w - q * m.t + m.c)
    return busy, instances, worst


def specs_from_database(db, *, jitter_s: Seconds = 0.0, sporadic_s: Seconds | None = None) -> list[MessageSpec]:
    """Every message of a cantools database (CAN FD ones with BRS): periodic with ``cycle_time``
    (``GenMsgCycleTime``); else sporadic with the minimum inter-arrival time of ``GenMsgMinimumInterval``
    (ms) or, failing that, ``sporadic_s``; else blocking only. The deadline comes from a
    ``GenMsgDeadline``-style attribute (ms) when the DBC has one, else it is the period."""
    specs = []
    for msg in db.messages:
        fd = bool(getattr(msg, "is_fd", False))
        if not fd and msg.length > 8:
            raise InputError(f"message {msg.name!r} is longer than 8 bytes and not CAN FD")
        deadline_ms = _message_attribute(db, msg, DEADLINE_ATTRIBUTES)
        interval_ms = _message_attribute(db, msg, (MIN_INTERVAL_ATTRIBUTE,))
        if msg.cycle_time:
            kind, period = PERIODIC, Fraction(msg.cycle_time, 1000)
        elif interval_ms:
            kind, period = SPORADIC, Fraction(interval_ms) / 1000
        elif sporadic_s is not None:
            kind, period = SPORADIC, exact(sporadic_s, "sporadic minimum inter-arrival time")
        else:
            kind, period = BLOCKING, None
        specs.append(
            MessageSpec(
                name=msg.name,
                frame_id=msg.frame_id,
                extended=bool(msg.is_extended_frame),
                dlc=msg.length,
                period_s=period,
                deadline_s=Fraction(deadline_ms) / 1000 if deadline_ms and period is not None else None,
                jitter_s=jitter_s,
                fd=fd,
                kind=kind,
            )
        )
    return specs


def _message_attribute(db, msg, names: tuple[str, ...]):
    """A DBC message attribute's value, falling back to the attribute's default; None if not defined."""
    dbc_msg = getattr(msg, "dbc", None)
    dbc_db = getattr(db, "dbc", None)
    for name in names:
        if dbc_msg is not None and name in dbc_msg.attributes:
            return dbc_msg.attributes[name].value
        definitions = getattr(dbc_db, "attribute_definitions", {}) if dbc_db is not None else {}
        if name in definitions:
            return definitions[name].default_value
    return None
