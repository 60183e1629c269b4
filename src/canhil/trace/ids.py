"""Intrusion-detection checks on a log: what an IDS engineer looks for in the frames of a CAN bus.

Streaming, constant memory per message:

- ``too_fast``: frames of a periodic message closer together than half its cycle time (an injector or a replayer
  sends between the real frames; the frequency-based IDS of the literature);
- ``unknown_ids``: identifiers the DBC does not define (up to 50 listed);
- ``counter``: alive counters that repeat or jump (E2E messages; for secured frames, of the authentic PDU);
- ``freshness``: SecOC freshness values (CAN FD frames of a DBC message with the SecOC trailer) that repeat, jump
  or go back — a replay or a forgery that guessed ahead;
- ``mac_failures``: with a key file, the frames whose authenticator does not verify, by kind;
- ``error_bursts``: runs of error frames (the next error within 5 ms of the last), with the periodic messages
  overdue at the burst's end (none of their frames for more than a cycle: the errors' target, whose frames
  are destroyed), and ``bus_off_suspected`` when a burst holds 32 or more error frames (enough to drive a
  transmitter's TEC to 256).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from canhil.bus.candump import LogFrame
from canhil.codec.e2e import COUNTER_BYTE, COUNTER_MODULO
from canhil.codec.messages import MessageCodec
from canhil.secure.keys import Key
from canhil.secure.secoc import PROFILE_1, SecOCReceiver

FAST_FACTOR = 0.5
BURST_GAP_S = 0.005
BUS_OFF_ERRORS = 32
MAX_LISTED = 50


class _Burst:
    def __init__(self, t: float) -> None:
        self.start = self.end = t
        self.errors = 0
        self.overdue: list[str] = []

    def to_dict(self) -> dict[str, Any]:
        return {"start_s": self.start, "end_s": self.end, "error_frames": self.errors, "overdue": self.overdue,
                "bus_off_suspected": self.errors >= BUS_OFF_ERRORS}


class IntrusionDetector:
    """Feed every frame of a log with :meth:`add`, then :meth:`result`; ``keys`` enables MAC verification."""

    def __init__(self, codecs: dict[tuple[int, bool], MessageCodec], keys: dict[str, Key] | None = None) -> None:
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
        keys = keys or {}
        self._receivers = {c.name: SecOCReceiver(c.frame_id, keys[c.name], pdu_length=c.length)
                           for c in codecs.values() if c.name in keys}
        self._bursts: list[_Burst] = []
        self._burst: _Burst | None = None
        self.burst_count = 0
        self.bus_off_suspected = 0
        self.targets: Counter[str] = Counter()  # overdue messages over all bursts

    def add(self, frame: LogFrame) -> LogFrame:
        """Check one frame; returns it with a SecOC-secured PDU cut to its authentic part (for the review)."""
        codec = None if frame.error else self.codecs.get((frame.can_id, frame.extended))
        return self.check(frame, codec)

    def check(self, frame: LogFrame, codec: MessageCodec | None) -> LogFrame:
        """:meth:`add` for a caller that has looked up the frame's message (``codec``, None if unknown)."""
        # one unpacking: reading a NamedTuple's fields by name is a generic attribute lookup each (hot path)
        _, t, _, can_id, extended, pdu, remote, error, fd_flags, _, _ = frame
        if self._burst is not None and t - self._burst.end > BURST_GAP_S:
            self._close_burst()
        if error:
            if self._burst is None:
                self._burst = _Burst(t)
            self._burst.errors += 1
            self._burst.end = t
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
        if fd_flags is not None and len(pdu) == codec.length + PROFILE_1.trailer_bytes:
            self._secured(codec, pdu)
            pdu = pdu[: codec.length]
            frame = frame._replace(data=pdu)
        if codec.data_id is not None and len(pdu) == codec.length:
            self._counter(name, pdu[COUNTER_BYTE] & 0x0F)
        return frame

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

    def _secured(self, codec: MessageCodec, secured: bytes) -> None:
        name = codec.name
        self.secured[name] += 1
        fv = secured[codec.length]  # the truncated freshness value (8 bits)
        last = self._last_fv.get(name)
        self._last_fv[name] = fv
        if last is not None:
            delta = (fv - last) % 256
            if delta != 1:
                kind = "repeated" if delta == 0 else "backwards" if delta > 128 else "jump"
                self.freshness.setdefault(name, Counter())[kind] += 1
        receiver = self._receivers.get(name)
        if receiver is not None:
            receiver.verify(secured)

    def _close_burst(self) -> None:
        burst = self._burst
        if burst is not None:
            self.burst_count += 1
            self.bus_off_suspected += burst.errors >= BUS_OFF_ERRORS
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
            "mac_failures": {n: {k: v for k, v in r.failures.items() if v} for n, r in self._receivers.items()},
            "error_bursts": self.burst_count,
            "error_burst_targets": dict(self.targets),
            "bus_off_suspected": self.bus_off_suspected,
            "error_burst_list": bursts,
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
    alerts += [f"{name}: SecOC MAC failures {kinds}" for name, kinds in r["mac_failures"].items() if kinds]
    if r["error_bursts"]:
        targets = ", ".join(f"{k} ({v})" for k, v in r["error_burst_targets"].items()) or "none"
        alerts.append(f"{r['error_bursts']} error-frame bursts, {r['bus_off_suspected']} of 32+ errors (bus-off "
                      f"suspected); overdue after them: {targets}")
    return alerts
