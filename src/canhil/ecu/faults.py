"""End-to-end faults an ECU can be told to commit on its own outgoing frames, to test the receivers.

A fault is ``MESSAGE:KIND:START-END`` (seconds of emulated time), e.g. ``VDM_Sensors:crc:2.0-2.3``:

=========  =========================================================================================
kind       what the sender does while the fault is active
=========  =========================================================================================
drop       sends nothing (the receiver times out)
crc        sends the frame with its CRC byte corrupted
repeat     sends the previous frame again, counter and all, instead of new data
skip       advances its alive counter by 3 per frame (frames look lost: wrong sequence)
stale      replays the frame it sent 8 frames earlier (old data, old counter)
length     sends the frame one byte short
=========  =========================================================================================
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from typing import NamedTuple

from canhil.codec.e2e import E2ESender
from canhil.codec.messages import MessageCodec
from canhil.errors import InputError

KINDS = ("drop", "crc", "repeat", "skip", "stale", "length")
_STALE_DEPTH = 8


class Fault(NamedTuple):
    """One fault an ECU injects into its own frames of ``message``: ``kind`` from ``start_ns`` to ``end_ns``."""

    message: str
    kind: str
    start_ns: int
    end_ns: int

    @classmethod
    def parse(cls, text: str) -> Fault:
        parts = text.split(":")
        if len(parts) != 3 or "-" not in parts[2]:
            raise InputError(f"fault {text!r}: expected MESSAGE:KIND:START-END (seconds)")
        message, kind, span = parts
        if kind not in KINDS:
            raise InputError(f"fault {text!r}: unknown kind {kind!r} (known: {', '.join(KINDS)})")
        start_s, _, end_s = span.partition("-")
        try:
            start, end = float(start_s), float(end_s)
        except ValueError:
            raise InputError(f"fault {text!r}: START and END must be numbers of seconds") from None
        if not 0 <= start < end:
            raise InputError(f"fault {text!r}: need 0 <= START < END")
        return cls(message, kind, round(start * 1e9), round(end * 1e9))


class FaultPlan:
    """The faults of one ECU; :meth:`outgoing` turns a message's values into the payloads actually sent. It
    holds the ECU's recent payloads too and is never compared."""

    __slots__ = ("faults", "_history")

    def __init__(self, faults: tuple[Fault, ...] = ()) -> None:
        self.faults = faults
        self._history: dict[str, deque[bytes]] = {}

    def __repr__(self) -> str:
        return f"FaultPlan({self.faults!r})"

    @classmethod
    def parse(cls, texts: Iterable[str]) -> FaultPlan:
        return cls(tuple(Fault.parse(t) for t in texts))

    def check_messages(self, names: Iterable[str]) -> None:
        """Refuse faults aimed at messages this ECU does not send."""
        known = set(names)
        for f in self.faults:
            if f.message not in known:
                raise InputError(f"fault on {f.message!r}: this ECU sends only {', '.join(sorted(known))}")

    def active(self, message: str, now_ns: int) -> str | None:
        for f in self.faults:
            if f.message == message and f.start_ns <= now_ns < f.end_ns:
                return f.kind
        return None

    def outgoing(self, codec: MessageCodec, sender: E2ESender, values: Mapping[str, float],
                 now_ns: int) -> list[bytes]:
        """The payloads to send for one release of ``codec``'s message (none, one normal, or one faulty);
        ``sender`` is the ECU's alive counter of that message."""
        if not self.faults:  # nothing to corrupt, and no fault will ever ask for the history
            return [codec.encode(values, counter=sender.next_counter(), clamp=True)]
        kind = self.active(codec.name, now_ns)
        history = self._history.get(codec.name)
        if history is None:
            history = self._history[codec.name] = deque(maxlen=_STALE_DEPTH)
        if kind == "drop":
            return []
        if kind == "repeat" and history:
            return [history[-1]]
        if kind == "stale" and len(history) == _STALE_DEPTH:
            return [history[0]]
        if kind == "skip":
            sender.next_counter()
            sender.next_counter()
        data = codec.encode(values, counter=sender.next_counter(), clamp=True)
        history.append(data)
        if kind == "crc":
            return [bytes([data[0] ^ 0x5A]) + data[1:]]
        if kind == "length":
            return [data[:-1]]
        return [data]
