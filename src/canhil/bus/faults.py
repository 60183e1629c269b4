"""Which transmissions fail and where, and the fault-confinement counters of a node.

Random errors: the bits of all transmission attempts form one stream in which bit errors are independent
with probability ``bit_error_rate``; the gap to the next erroneous bit is drawn from the geometric
distribution with a seeded generator, so a run is reproducible to the bit. Aimed errors hit the next
``count`` attempts of a chosen frame at a chosen bit (default: the ACK delimiter, the last bit whose error
still destroys the frame, so the most bus time is wasted). Aimed errors take precedence; random errors are
counted over the bits of the attempts that no aimed error hits.
"""

from __future__ import annotations

import math
import random
from typing import NamedTuple

from canhil.bus.frame import ERROR_DELIMITER_BITS, ERROR_FLAG_BITS, INTERMISSION_BITS, Frame
from canhil.errors import InputError

SUSPEND_BITS = 8
PASSIVE_LIMIT = 128
BUS_OFF_LIMIT = 256
RECOVERY_SEQUENCES = 128
RECESSIVE_SEQUENCE_BITS = 11
ACK_DELIMITER_FROM_END = 1 + 7 + INTERMISSION_BITS  # ACK delimiter, EOF, intermission


class NodeState(NamedTuple):
    """Fault-confinement view of one node: transmit/receive error counters and the resulting state."""

    tec: int
    rec: int
    state: str  # "error-active" | "error-passive" | "bus-off"

    @staticmethod
    def of(tec: int, rec: int, bus_off: bool) -> NodeState:
        if bus_off:
            return NodeState(tec, rec, "bus-off")
        passive = tec >= PASSIVE_LIMIT or rec >= PASSIVE_LIMIT
        return NodeState(tec, rec, "error-passive" if passive else "error-active")


class _Aim:
    """Aimed errors still to inject: the next ``count`` attempts of a frame (of ``node``, if given) at ``bit``.
    Never compared or printed."""

    __slots__ = ("can_id", "extended", "node", "count", "bit")

    def __init__(self, can_id: int, extended: bool, node: str | None, count: int, bit: int | None) -> None:
        self.can_id = can_id
        self.extended = extended
        self.node = node
        self.count = count
        self.bit = bit

    def hits(self, node: str, frame: Frame) -> bool:
        return (
            self.count > 0
            and frame.can_id == self.can_id
            and frame.extended == self.extended
            and (self.node is None or self.node == node)
        )


class FaultModel:
    """Decides, per transmission attempt, whether a bit error destroys it and at which bit (from SOF)."""

    def __init__(self, bit_error_rate: float = 0.0, *, seed: int = 0, flag_bits: int = ERROR_FLAG_BITS) -> None:
        if not 0.0 <= bit_error_rate <= 1.0:
            raise InputError(f"bit error rate must be within 0..1, got {bit_error_rate}")
        if not ERROR_FLAG_BITS <= flag_bits <= 2 * ERROR_FLAG_BITS:
            raise InputError(f"error flag length must be 6..12 bits (superposition), got {flag_bits}")
        self.bit_error_rate = bit_error_rate
        self.flag_bits = flag_bits
        self._rng = random.Random(seed)
        self._aims: list[_Aim] = []
        self._gap = self._draw_gap()

    def aim(
        self,
        can_id: int,
        *,
        extended: bool = False,
        count: int = 1,
        bit: int | None = None,
        node: str | None = None,
    ) -> None:
        """Destroy the next ``count`` attempts of this frame ID (from ``node``, if given) at ``bit``."""
        if count < 1 or (bit is not None and bit < 0):
            raise InputError(f"aimed error needs count >= 1 and bit >= 0, got count={count}, bit={bit}")
        self._aims.append(_Aim(can_id, extended, node, count, bit))

    def aimed(self, can_id: int, *, extended: bool = False, node: str | None = None) -> int:
        """How many aimed errors at this frame ID (from ``node``) are still to come."""
        return sum(a.count for a in self._aims if a.can_id == can_id and a.extended == extended and a.node == node)

    def disarm(self, can_id: int, *, extended: bool = False, node: str | None = None) -> None:
        """Drop the aimed errors at this frame ID (from ``node``) that are still to come."""
        self._aims = [a for a in self._aims if not (a.can_id == can_id and a.extended == extended and a.node == node)]

    def peek(self, node: str, frame: Frame, bits: int) -> int | None:
        """The error bit of the next attempt of ``frame`` (``bits`` long), or None; changes nothing."""
        return self._decide(node, frame, bits, consume=False)

    def take(self, node: str, frame: Frame, bits: int) -> int | None:
        """Like :meth:`peek`, and moves on to the next attempt."""
        return self._decide(node, frame, bits, consume=True)

    def error_frame_bits(self, error_bit: int) -> int:
        """Bus time of an attempt destroyed at ``error_bit``: the bits sent, flag, delimiter, intermission."""
        return error_bit + 1 + self.flag_bits + ERROR_DELIMITER_BITS + INTERMISSION_BITS

    def _decide(self, node: str, frame: Frame, bits: int, *, consume: bool) -> int | None:
        last = bits - ACK_DELIMITER_FROM_END  # later bits (EOF, intermission) do not destroy the frame
        for aim in self._aims:
            if aim.hits(node, frame):
                if consume:
                    aim.count -= 1
                return last if aim.bit is None else min(aim.bit, last)
        if self._gap is None:
            return None
        if self._gap <= last:
            error = self._gap
            if consume:
                self._gap = self._draw_gap()
            return error
        if consume:
            self._gap -= last + 1
        return None

    def _draw_gap(self) -> int | None:
        p = self.bit_error_rate
        if p == 0.0:
            return None
        if p == 1.0:
            return 0
        return int(math.log(1.0 - self._rng.random()) / math.log1p(-p))
