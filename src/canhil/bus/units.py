"""Exact time values for the bus: bit times are ``int``, or ``Fraction`` where a period is not whole."""

from __future__ import annotations

from fractions import Fraction

from canhil.errors import InputError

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
