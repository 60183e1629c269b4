"""Intrusion-detection checks on a log: what an IDS engineer looks for in the frames of a CAN bus.

Streaming, constant memory per message:

- ``too_fast``: frames of a periodic message closer together than half its cycle time (an injector or a replayer
  sends between the real frames; the frequency-based IDS of the literature);
- ``unknown_ids``: identifiers the DBC does not define (up to 50 listed);
- ``counter``: alive counters that repeat or jump (E2E messages; for secured frames, of the authentic PDU);
- ``freshness``: SecOC freshness values (CAN FD frames of a DBC message with the SecOC trailer) that repeat, jump
  or go back — a replay or a forgery that guessed ahead;
- ``mac_failures``: with a key file, the frames of a keyed message that the vehicle's SecOC receiver rejects, by
  kind: every frame of that message is verified whatever its shape, so a classical (unsecured) frame or one of
  the wrong length is a ``length`` failure. Only frames that verify go on to the review (as their authentic
  PDU); the others are reported here, never counted as the controller's. The receiver joins the stream as
  :class:`~canhil.secure.secoc.JoiningReceiver` does (``secoc_sync``: where it synchronised, and how many frames
  came before);
- ``error_bursts``: runs of error frames, with the periodic messages overdue at the burst's end (none of their
  frames for more than a cycle: the errors' target, whose frames are destroyed), and ``bus_off_suspected``: the
  bus-offs its errors can cause, one per 32 (each error raises the transmitter's TEC by 8, so 32 in a row take
  it from 0, where it restarts after a recovery, to 256). How far apart two errors of one burst may be is
  derived from the bus (:func:`retry_gaps`); without a bit rate it is a fixed 5 ms.
"""

from __future__ import annotations

from collections import Counter
from fractions import Fraction
from typing import Any, NamedTuple

from canhil.bus.candump import LogFrame
from canhil.bus.canfd import fd_length
from canhil.bus.frame import ERROR_DELIMITER_BITS, ERROR_FLAG_BITS, INTERMISSION_BITS
from canhil.bus.rta import MessageSpec, analyze
from canhil.codec.e2e import COUNTER_BYTE, COUNTER_MODULO
from canhil.codec.messages import MessageCodec
from canhil.errors import CanhilError, InputError
from canhil.secure.keys import Key
from canhil.secure.secoc import PROFILE_1, JoiningReceiver

FAST_FACTOR = 0.5
BURST_GAP_S = 0.005  # the gap between the errors of one burst when the bus's bit rate is unknown
BUS_OFF_ERRORS = 32
MAX_LISTED = 50
ERROR_FRAME_MAX_BITS = 2 * ERROR_FLAG_BITS + ERROR_DELIMITER_BITS + INTERMISSION_BITS  # flags superposed: 23
SUSPEND_BITS = 8  # an error-passive transmitter waits this long more before it sends again
NOT_SECURITY = ("unsynchronised",)  # receiver counts that are no finding against a frame


class RetryGap(NamedTuple):
    """How late the next error of a burst aimed at one message can come (see :func:`retry_gaps`)."""

    gap_s: float
    period_s: float
    wcrt_s: float


def retry_gaps(codecs: dict[tuple[int, bool], MessageCodec], secured: set[str], bitrate: int,
               data_bitrate: int) -> dict[str, RetryGap]:
    """For each periodic message v of the DBC, the longest time from one error frame that destroyed v's frame
    to the next error frame when that frame is destroyed again on its retransmission (a bus-off attack hits
    every attempt):

        G_v = E + S + R_v

    E = 23 bits, the longest error frame (error flags of 6 bits superposed up to 12, the 8-bit delimiter, the
    3-bit intermission) after which the bus is idle; S = 8 bits, the suspend transmission of an error-passive
    transmitter (a victim's TEC passes 128 after 16 hits); R_v the worst-case response time of v from the
    revised analysis of Davis et al. 2007 (:func:`canhil.bus.rta.analyze`, no jitter) over the DBC's messages
    at ``bitrate``: from the moment v is pending to its frame's end it may wait for one lower-priority frame
    that started first (B_v: after a suspend, a lower-priority frame can win), for every higher-priority frame
    released meanwhile, and takes its own worst-case length C_v, within which the error is placed. A message in
    ``secured`` is its SecOC-secured CAN FD frame (PDU and trailer, the data phase at ``data_bitrate``).
    Messages without a cycle time have no G (they are never a burst's target). When the DBC's periodic traffic
    overloads the bus at ``bitrate`` no R_v is bounded: an :class:`InputError` says so (the review then falls
    back to the fixed gap)."""
    specs, periodic = [], {}
    trailer = PROFILE_1.trailer_bytes
    for c in codecs.values():
        fd = c.name in secured or c.length > 8 or bool(getattr(c.message, "is_fd", False))
        dlc = fd_length(c.length + (trailer if c.name in secured else 0)) if fd else c.length
        period = Fraction(c.cycle_time_ms, 1000) if c.cycle_time_ms else None
        specs.append(MessageSpec(c.name, c.frame_id, c.extended, dlc, period, fd=fd))
        if period is not None:
            periodic[c.name] = period
    report = analyze(specs, bitrate, data_bitrate)
    if not report.bounded:
        raise InputError(f"the DBC's periodic traffic needs {float(report.utilization) * 100:.0f} % of the bus at "
                         f"{bitrate} bit/s: no retransmission time is bounded")
    wcrt = {r.name: r.wcrt_s for r in report.results}
    overhead = Fraction(ERROR_FRAME_MAX_BITS + SUSPEND_BITS, bitrate)
    return {name: RetryGap(float(overhead + wcrt[name]), float(period), float(wcrt[name]))
            for name, period in periodic.items()}


class _Burst:
    def __init__(self, t: float) -> None:
        self.start = self.end = t
        self.errors = 0
        self.gap = BURST_GAP_S  # the next error continues the burst if it comes within this after the last
        self.max_gap = 0.0  # the longest gap between two of its errors
        self.overdue: list[str] = []

    def to_dict(self) -> dict[str, Any]:
        return {"start_s": self.start, "end_s": self.end, "error_frames": self.errors, "overdue": self.overdue,
                "max_gap_s": self.max_gap, "bus_off_suspected": self.errors >= BUS_OFF_ERRORS,
                "bus_offs": self.errors // BUS_OFF_ERRORS}


class IntrusionDetector:
    """Feed every frame of a log with :meth:`add`, then :meth:`result`; ``keys`` enables MAC verification,
    ``bitrate`` (and ``data_bitrate`` for CAN FD) the burst gaps derived from the bus."""

    def __init__(self, codecs: dict[tuple[int, bool], MessageCodec], keys: dict[str, Key] | None = None, *,
                 bitrate: int | None = None, data_bitrate: int | None = None) -> None:
        self.codecs = codecs
        self.cycles = {c.name: c.cycle_time_ms / 1000 for c in codecs.values() if c.cycle_time_ms}
        self._too_fast_s = {name: FAST_FACTOR * cycle for name, cycle in self.cycles.items()}
        self._last_t: dict[str, float] = {}
        self._last_counter: dict[str, int] = {}
        self._last_fv: dict[str, int] = {}
        self.too_fast: Counter[str] = Counter()
        self.unknown: Counter[str] = Counter()
        self.counter: dict[str, dict[str, int]] = {}  # plain dicts: a Counter's += costs twice, on every bad frame
        self.freshness: dict[str, Counter[str]] = {}
        self.secured: Counter[str] = Counter()
        self.unverified: Counter[str] = Counter()  # secured frames of messages without a key: used unverified
        keys = keys or {}
        self._receivers = {c.name: JoiningReceiver(c.frame_id, keys[c.name], pdu_length=c.length)
                           for c in codecs.values() if c.name in keys}
        self._bursts: list[_Burst] = []
        self._burst: _Burst | None = None
        self.burst_count = 0
        self.bus_off_suspected = 0
        self.targets: Counter[str] = Counter()  # overdue messages over all bursts
        self.bitrate, self.data_bitrate = bitrate, data_bitrate or bitrate
        self.gaps: dict[str, RetryGap] = {}  # at the first error frame (the analysis of a large DBC takes seconds)
        self.gap_note = "" if bitrate is not None else \
            f"error bursts grouped with a fixed {BURST_GAP_S * 1000:g} ms gap: give the bit rate to derive it"
        self._gaps_known = bitrate is None
        self._floor_gap = BURST_GAP_S
        self._due_after: dict[str, float] = {}

    def _derive_gaps(self) -> None:
        self._gaps_known = True
        assert self.bitrate is not None
        try:
            self.gaps = retry_gaps(self.codecs, set(self._receivers), self.bitrate, self.data_bitrate)
        except CanhilError as exc:  # a DBC the analysis cannot take (e.g. two messages on one identifier)
            self.gap_note = f"error bursts grouped with a fixed {BURST_GAP_S * 1000:g} ms gap: {exc}"
            return
        # an error when no message of the DBC can be pending (a frame of an unknown sender): the shortest G
        self._floor_gap = min((g.gap_s for g in self.gaps.values()), default=BURST_GAP_S)
        # a message may be pending again this long after its last frame: its next release came a period after
        # the last one, which it may have waited up to R_v for (the analysis has no release jitter: a log
        # does not show it)
        self._due_after = {n: g.period_s - g.wcrt_s for n, g in self.gaps.items()}

    def add(self, frame: LogFrame) -> LogFrame | None:
        """Check one frame; returns it with a SecOC-secured PDU cut to its authentic part (for the review), or
        None for a frame of a keyed message that does not verify (the vehicle would not use it)."""
        codec = None if frame.error else self.codecs.get((frame.can_id, frame.extended))
        return self.check(frame, codec)

    def check(self, frame: LogFrame, codec: MessageCodec | None) -> LogFrame | None:
        """:meth:`add` for a caller that has looked up the frame's message (``codec``, None if unknown)."""
        # one unpacking: reading a NamedTuple's fields by name is a generic attribute lookup each (hot path)
        _, t, _, can_id, extended, pdu, remote, error, fd_flags, _, _ = frame
        burst = self._burst
        if burst is not None and t - burst.end > burst.gap:
            self._close_burst()
            burst = None
        if error:
            if not self._gaps_known:
                self._derive_gaps()
            if burst is None:
                burst = self._burst = _Burst(t)
            elif t - burst.end > burst.max_gap:
                burst.max_gap = t - burst.end
            burst.errors += 1
            burst.end = t
            if self.gaps:
                burst.gap = self._retry_gap(t)
            return frame
        if codec is None:
            name = f"{can_id:08X}" if extended else f"{can_id:03X}"
            if name in self.unknown or len(self.unknown) < MAX_LISTED:
                self.unknown[name] += 1
            return frame
        if remote:
            return frame
        name = codec.name
        limit, last = self._too_fast_s.get(name), self._last_t.get(name)  # the rate check, inline (hot path)
        if limit is not None and last is not None and t - last < limit:
            self.too_fast[name] += 1
        self._last_t[name] = t
        shaped = fd_flags is not None and len(pdu) == codec.length + PROFILE_1.trailer_bytes
        if shaped:
            self._freshness(codec, pdu)
        receiver = self._receivers.get(name) if self._receivers else None
        if receiver is not None:  # a keyed message: every frame is verified, whatever its shape
            authentic = receiver.verify(pdu)
            if authentic is None:
                return None
            pdu = authentic
            frame = frame._replace(data=pdu)
        elif shaped:
            self.unverified[name] += 1
            pdu = pdu[: codec.length]
            frame = frame._replace(data=pdu)
        if codec.data_id is not None and len(pdu) == codec.length:
            self._counter(name, pdu[COUNTER_BYTE] & 0x0F)
        return frame

    def _retry_gap(self, t: float) -> float:
        """The longest G_v over the messages whose frame this error may have destroyed: those that may be pending
        at ``t`` (never seen, or seen long enough ago that their next frame may be due)."""
        last_t, due = self._last_t, self._due_after
        pending = [g.gap_s for name, g in self.gaps.items() if name not in last_t or t - last_t[name] >= due[name]]
        return max(pending, default=self._floor_gap)

    def _counter(self, name: str, value: int) -> None:
        last = self._last_counter.get(name)
        self._last_counter[name] = value
        if last is None:
            return
        delta = (value - last) % COUNTER_MODULO
        if delta != 1:
            counts = self.counter.get(name)
            if counts is None:
                counts = self.counter[name] = {}
            kind = "repeated" if delta == 0 else "jump"
            counts[kind] = counts.get(kind, 0) + 1

    def _freshness(self, codec: MessageCodec, secured: bytes) -> None:
        """The truncated freshness value (8 bits) of a frame in the secured shape: repeated, backwards, jumps."""
        name = codec.name
        self.secured[name] += 1
        fv = secured[codec.length]
        last = self._last_fv.get(name)
        self._last_fv[name] = fv
        if last is not None:
            delta = (fv - last) % 256
            if delta != 1:
                kind = "repeated" if delta == 0 else "backwards" if delta > 128 else "jump"
                self.freshness.setdefault(name, Counter())[kind] += 1

    def _close_burst(self) -> None:
        burst = self._burst
        if burst is not None:
            self.burst_count += 1
            self.bus_off_suspected += burst.errors // BUS_OFF_ERRORS
            burst.overdue = [n for n, cycle in self.cycles.items()
                             if n in self._last_t and burst.end - self._last_t[n] > cycle]
            self.targets.update(burst.overdue)
            if len(self._bursts) < MAX_LISTED:
                self._bursts.append(burst)
        self._burst = None

    def result(self) -> dict[str, Any]:
        self._close_burst()
        bursts = [b.to_dict() for b in self._bursts]
        out: dict[str, Any] = {
            "too_fast": dict(self.too_fast),
            "unknown_ids": dict(self.unknown),
            "counter": {k: dict(v) for k, v in self.counter.items()},
            "freshness": {k: dict(v) for k, v in self.freshness.items()},
            "secured_frames": dict(self.secured),
            "mac_failures": {n: {k: v for k, v in r.failures.items() if v and k not in NOT_SECURITY}
                             for n, r in self._receivers.items()},
            "secoc_accepted": {n: r.accepted for n, r in self._receivers.items()},
            "secoc_sync": {n: {"synchronised": r.synchronised, "freshness": r.synchronised_at,
                               "frames_before": r.failures["unsynchronised"]} for n, r in self._receivers.items()},
            "secured_unverified": dict(self.unverified),
            "error_bursts": self.burst_count,
            "error_burst_targets": dict(self.targets),
            "bus_off_suspected": self.bus_off_suspected,
            "error_burst_list": bursts,
            "burst_gap": {"derived_from_bus": bool(self.gaps), "note": self.gap_note,
                          "by_message_s": {n: g.gap_s for n, g in self.gaps.items()}},  # empty: no error frame
        }
        out["alerts"] = _alerts(out)
        return out


def _alerts(r: dict[str, Any]) -> list[str]:
    """One line per finding, for the text review."""
    alerts = [f"{name}: {n} frames faster than half the cycle time" for name, n in r["too_fast"].items()]
    if r["unknown_ids"]:
        alerts.append(f"unknown identifiers: {', '.join(sorted(r['unknown_ids']))}")
    alerts += [f"{name}: alive counter {kinds}" for name, kinds in r["counter"].items()]
    alerts += [f"{name}: SecOC freshness {kinds}" for name, kinds in r["freshness"].items()]
    alerts += [f"{name}: SecOC rejected {sum(kinds.values())} frames {kinds} (not used by the review)"
               for name, kinds in r["mac_failures"].items() if kinds]
    alerts += [f"{name}: SecOC freshness never synchronised ({s['frames_before']} frames, none verified in "
               "sequence): no frame used" for name, s in r["secoc_sync"].items() if not s["synchronised"]
               and s["frames_before"]]
    if r["error_bursts"]:
        targets = ", ".join(f"{k} ({v})" for k, v in r["error_burst_targets"].items()) or "none"
        alerts.append(f"{r['error_bursts']} error-frame bursts, {r['bus_off_suspected']} bus-offs suspected (one per "
                      f"32 errors of a burst); overdue after them: {targets}")
    return alerts
