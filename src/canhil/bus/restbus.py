"""The rest of the bus: periodic traffic of a DBC's messages at their ``GenMsgCycleTime``.

Release k of a message happens at ``offset + k·period (+ jitter_k)`` in bit times, computed from k each time
(no drift), as an exact Fraction where the period is not a whole number of bits. Phasing ``synchronous``
releases every message at 0 (the critical instant of the response-time analysis); ``random`` draws each
offset from [0, period) with the seed. Jitter is a seeded whole number of bits in [0, jitter).

Payloads: ``random`` (fresh seeded bytes per release), ``zeros``, or ``worst``: zero bytes charged at the
worst-case stuffed length (``Release.length == "worst"``), which no real content reaches; it is what the
analysis assumes, so a synchronous ``worst`` run can meet its bounds exactly.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction

from canhil.bus.frame import Frame
from canhil.bus.units import BitTime, BitTiming, bit_time, exact
from canhil.errors import InputError

PHASINGS = ("synchronous", "random")
PAYLOADS = ("random", "zeros", "worst")
UNKNOWN_SENDER = "restbus"  # node name for messages whose DBC names no sender


@dataclass(frozen=True, slots=True)
class Release:
    """A frame handed to its node's transmit queue at ``time`` (bit times)."""

    time: BitTime
    node: str
    frame: Frame
    message: str
    length: str = "exact"  # how the engine charges it: "exact" or "worst"


@dataclass(frozen=True, slots=True)
class PeriodicMessage:
    """One periodic message in bit-time units."""

    name: str
    node: str
    can_id: int
    extended: bool
    dlc: int
    period: Fraction
    offset: Fraction = Fraction(0)
    jitter: Fraction = Fraction(0)


class Restbus:
    """A time-ordered stream of releases of periodic messages."""

    def __init__(self, messages: Iterable[PeriodicMessage], *, seed: int = 0, payload: str = "random") -> None:
        if payload not in PAYLOADS:
            raise InputError(f"payload must be one of {', '.join(PAYLOADS)}, got {payload!r}")
        self.messages = list(messages)
        for m in self.messages:
            if m.period <= 0 or not 0 <= m.jitter < m.period:
                raise InputError(f"message {m.name!r}: need period > 0 and 0 <= jitter < period")
        self.payload = payload
        self.length = "worst" if payload == "worst" else "exact"  # how the engine charges the frames
        self._rng = random.Random(f"{seed}:payload")
        self._frames = [Frame(m.can_id, bytes(m.dlc), m.extended) for m in self.messages]
        # (offset, period, jitter bound) as ints where whole: Fraction arithmetic costs ~10x int arithmetic
        self._timing = [(bit_time(m.offset), bit_time(m.period), math.ceil(m.jitter)) for m in self.messages]
        self._heap: list[tuple[BitTime, int, int]] = []  # (time, message index, release number)
        for i in range(len(self.messages)):
            self._schedule(i, 0)

    @classmethod
    def from_database(
        cls,
        db,
        timing: BitTiming,
        *,
        senders_excluded: Iterable[str] = (),
        messages_excluded: Iterable[str | int] = (),
        phasing: str = "synchronous",
        seed: int = 0,
        jitter_s: float | Fraction = 0.0,
        payload: str = "random",
        rate_scale: float | Fraction = 1,
    ) -> Restbus:
        """Periodic messages of a cantools database; messages sent by ``senders_excluded`` (the ECUs emulated
        elsewhere) or named (or numbered) in ``messages_excluded`` are left out, as are aperiodic ones.
        ``rate_scale`` multiplies every message's rate (its cycle time is divided by it, to the nearest bit time):
        the load scale."""
        bitrate = timing.bitrate
        scale = exact(rate_scale, "rate scale")
        if scale <= 0:
            raise InputError(f"rate scale must be > 0, got {rate_scale}")
        if phasing not in PHASINGS:
            raise InputError(f"phasing must be one of {', '.join(PHASINGS)}, got {phasing!r}")
        jitter = exact(jitter_s, "jitter") * bitrate
        if jitter < 0:
            raise InputError(f"jitter must be >= 0, got {jitter_s}")
        skip_senders, skip_messages = set(senders_excluded), set(messages_excluded)
        rng = random.Random(f"{seed}:phasing")
        messages = []
        for msg in db.messages:
            if not msg.cycle_time or msg.name in skip_messages or msg.frame_id in skip_messages:
                continue
            if skip_senders.intersection(msg.senders or ()):
                continue
            if getattr(msg, "is_fd", False) or msg.length > 8:
                raise InputError(f"message {msg.name!r} is CAN FD or longer than 8 bytes (classical CAN only)")
            period = Fraction(msg.cycle_time, 1000) * bitrate
            if scale != 1:  # a scaled period is rounded to whole bit times: Fraction periods cost ~100x in the engine
                period = Fraction(max(1, round(period / scale)))
            if jitter >= period:
                raise InputError(f"jitter {float(jitter_s) * 1e6:g} µs is not below the period of message "
                                 f"{msg.name!r} ({float(period / bitrate) * 1e3:g} ms)")
            offset = Fraction(rng.randrange(max(1, math.floor(period)))) if phasing == "random" else Fraction(0)
            node = msg.senders[0] if msg.senders else UNKNOWN_SENDER
            ext = bool(msg.is_extended_frame)
            messages.append(PeriodicMessage(msg.name, node, msg.frame_id, ext, msg.length, period, offset, jitter))
        return cls(messages, seed=seed, payload=payload)

    @property
    def nodes(self) -> list[str]:
        """Sender nodes, in order of first appearance."""
        return list(dict.fromkeys(m.node for m in self.messages))

    def next_time(self) -> BitTime | None:
        return self._heap[0][0] if self._heap else None

    def releases(self, until: BitTime) -> Iterator[Release]:
        """All releases at or before ``until`` not yet returned, in time order (ties: DBC order)."""
        for t, i, frame in self._due(until):
            m = self.messages[i]
            yield Release(t, m.node, frame, m.name, self.length)

    def _due(self, until: BitTime) -> Iterator[tuple[BitTime, int, Frame]]:
        """(time, message index, frame) of the releases up to ``until``; no Release objects (the fast path)."""
        heap, frames, rng, fresh = self._heap, self._frames, self._rng, self.payload == "random"
        while heap and heap[0][0] <= until:
            t, i, k = heapq.heappop(heap)
            self._schedule(i, k + 1)
            frame = frames[i]
            yield t, i, frame.with_data(rng.randbytes(len(frame.data))) if fresh else frame

    def _schedule(self, i: int, k: int) -> None:
        offset, period, jitter = self._timing[i]
        t = offset + k * period
        if jitter:
            t += self._rng.randrange(jitter)
        heapq.heappush(self._heap, (bit_time(t) if type(t) is Fraction else t, i, k))

