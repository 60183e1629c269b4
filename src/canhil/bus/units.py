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


def check_bitrate(bitrate: object) -> int:
    if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
        raise InputError(f"bit rate must be a positive whole number of bit/s, got {bitrate!r}")
    return bitrate
