"""Exact time values for the bus: bit times are ``int``, or ``Fraction`` where a period is not whole."""

from __future__ import annotations

import math
from fractions import Fraction

from canhil.errors import InputError
from canhil.record import Frozen

BitTime = int | Fraction


def exact(value: Fraction | float | int, what: str = "value") -> Fraction:
    """An exact Fraction; a float is read as the decimal it prints as (0.001 → 1/1000, not 0.001000…02)."""
    try:
        return Fraction(repr(value)) if isinstance(value, float) else Fraction(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: not a finite number: {value!r}") from exc


def bit_time(value: Fraction) -> BitTime:
    """Whole bit times as ``int``, so the engine stays on its fast integer path."""
    return value.numerator if value.denominator == 1 else value


MIN_BITRATE, MAX_BITRATE = 10_000, 8_000_000  # slowest classical CAN (ISO 11898-3) .. fastest CAN FD data phase


def check_bitrate(bitrate: object) -> int:
    if (isinstance(bitrate, bool) or not isinstance(bitrate, int)
            or not MIN_BITRATE <= bitrate <= MAX_BITRATE):
        raise InputError(f"bit rate must be a whole number of bit/s from {MIN_BITRATE} to {MAX_BITRATE}, "
                         f"got {bitrate!r}")
    return bitrate


NS_PER_S = 1_000_000_000


class BitTiming(Frozen):
    """The bit rate of one bus and every conversion between its bit times and seconds or nanoseconds.

    The one holder of the bit rate (and of the CAN FD data-phase rate, when the bus switches to one): the
    engine counts in nominal bit times, and whoever needs seconds (the
    monitor, the restbus, the ECU that maps its clock onto the bus, the trace) asks this object. Conversions
    are exact integer arithmetic; a clock instant maps to the bit time at or after it (``bits_ceil``) when a
    frame is queued, and to the last bit time at or before it (``bits_floor``) when the bus is run up to it.

    Immutable and compared by its two rates.
    """

    __slots__ = _fields = ("bitrate", "data_bitrate")
    bitrate: int
    data_bitrate: int | None

    def __init__(self, bitrate: int, data_bitrate: int | None = None) -> None:
        check_bitrate(bitrate)
        if data_bitrate is not None:
            check_bitrate(data_bitrate)  # below the bit rate is refused only when a frame needs it (engine)
        self._assign(locals())

    @property
    def bit_s(self) -> Fraction:
        """One bit time in seconds."""
        return Fraction(1, self.bitrate)

    def bits_ceil(self, t_ns: int) -> int:
        return -((-t_ns * self.bitrate) // NS_PER_S)

    def bits_floor(self, t_ns: int) -> int:
        return (t_ns * self.bitrate) // NS_PER_S

    def ns_ceil(self, bits: BitTime) -> int:
        """The first whole nanosecond at or after bit time ``bits``."""
        return -((-bits * NS_PER_S) // self.bitrate)

    def seconds(self, bits: BitTime) -> float:
        """Bit time as float seconds (correctly rounded: int / int and Fraction / int are exact until then)."""
        return float(bits / self.bitrate)

    def to_seconds(self, bits: BitTime) -> Fraction:
        return Fraction(bits) / self.bitrate

    def bits_at(self, seconds: Fraction | float | int) -> int:
        """The first whole bit time at or after ``seconds``; floats are read as the decimal they print as
        (0.001 s at 500 kbit/s is 500 bits, not 501)."""
        return math.ceil(exact(seconds, "time") * self.bitrate)
