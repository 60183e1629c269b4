"""The rest of the bus: periodic traffic of a DBC's messages at their ``GenMsgCycleTime``.

Release k of a message happens at ``offset + k·period (+ jitter_k)`` in bit times, computed from k each time
(no drift), as an exact Fraction where the period is not a whole number of bits. Phasing ``synchronous``
releases every message at 0 (the critical instant of the response-time analysis); ``random`` draws each
offset from [0, period) with the seed. Jitter is a seeded whole number of bits in [0, jitter).

Payloads: ``random`` (fresh seeded bytes per release), ``zeros``, or ``worst``: zero bytes charged at the
worst-case stuffed length (``Release.length == "worst"``), which no real content reaches; it is what the
analysis assumes, so a synchronous ``worst`` run can meet its bounds exactly.

The schedule, its jitter and its payloads run in the compiled core (``canhil._core.Schedule``), which queues
the releases straight into the engine (``Restbus.queue_due``): a Python object per release cost more than
the engine. Its random stream is Python's Mersenne Twister continued from the ``random.Random`` seeded here,
drawn as ``randbytes`` and ``randrange`` draw, so the payloads and jitter are those Python would draw.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterable, Iterator
from fractions import Fraction
from typing import TYPE_CHECKING, NamedTuple

from canhil._core import Schedule
from canhil.bus.frame import Frame, exact_bits, worst_bits
from canhil.bus.units import BitTime, BitTiming, bit_time, exact
from canhil.errors import InputError

if TYPE_CHECKING:
    from canhil.bus.engine import BusEngine

PHASINGS = ("synchronous", "random")
MAX_JITTER_BITS = 2**64  # the core draws jitter below this (about 73 000 years at 8 Mbit/s)
PAYLOADS = ("random", "zeros", "worst")
UNKNOWN_SENDER = "restbus"  # node name for messages whose DBC names no sender


class Release(NamedTuple):
    """A frame handed to its node's transmit queue at ``time`` (bit times)."""

    time: BitTime
    node: str
    frame: Frame
    message: str
    length: str = "exact"  # how the engine charges it: "exact" or "worst"


class PeriodicMessage(NamedTuple):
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
            if math.ceil(m.jitter) >= MAX_JITTER_BITS:
                raise InputError(f"message {m.name!r}: jitter of {float(m.jitter):g} bit times is not below 2**64")
        self.payload, self.seed = payload, seed
        self.length = "worst" if payload == "worst" else "exact"  # how the engine charges the frames
        fresh = payload == "random"
        rng = random.Random(f"{seed}:payload")
        frames = [Frame(m.can_id, bytes(m.dlc), m.extended) for m in self.messages]
        charged = worst_bits if self.length == "worst" else exact_bits  # fixed payloads: one length per message
        # (offset, period) as ints where whole: Fraction arithmetic costs ~10x int arithmetic
        self._schedule = Schedule(
            [(m.name, m.node, f, bit_time(m.offset), bit_time(m.period), math.ceil(m.jitter),
              None if fresh else charged(f)) for m, f in zip(self.messages, frames)],
            fresh, rng.getstate()[1])
        # queue_due(engine, until) -> how many: queue the releases at or before ``until`` at their nodes in
        # ``engine`` (tagged with the message name, charged as ``length`` says), as :meth:`releases` would give
        # them. The compiled schedule's own method, not a method calling it: it runs at every end of frame.
        self.queue_due: Callable[[BusEngine, BitTime], int] = self._schedule.queue_into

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

    def rescaled(self, factor: float | Fraction, start: BitTime) -> Restbus:
        """The same messages at ``factor`` times their rates, released from bit time ``start`` on (each at its
        offset after it); periods are rounded to whole bit times, jitter kept below the new period."""
        scale = exact(factor, "rate scale")
        if not 0 < scale <= 100:
            raise InputError(f"restbus rate scale must be above 0 and at most 100, got {factor}")
        messages = []
        for m in self.messages:
            period = Fraction(max(1, round(m.period / scale)))
            messages.append(m._replace(period=period, offset=start + min(m.offset, period - 1),
                                       jitter=min(m.jitter, period - 1)))
        return Restbus(messages, seed=self.seed, payload=self.payload)

    @property
    def nodes(self) -> list[str]:
        """Sender nodes, in order of first appearance."""
        return list(dict.fromkeys(m.node for m in self.messages))

    def next_time(self) -> BitTime | None:
        return self._schedule.next_time()

    def releases(self, until: BitTime) -> Iterator[Release]:
        """All releases at or before ``until`` not yet returned, in time order (ties: DBC order); they are all
        drawn when the first is asked for."""
        for t, i, frame in self._schedule.take(until):
            m = self.messages[i]
            yield Release(t, m.node, frame, m.name, self.length)

