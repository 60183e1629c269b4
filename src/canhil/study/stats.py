"""Monte-Carlo summaries: fractions of good runs with a Wilson score interval."""

from __future__ import annotations

import math
from typing import Any

Z95 = 1.959963984540054  # two-sided 95 % normal quantile


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (good coverage for small n and p near 0 or 1)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _fraction(rows: list[dict[str, Any]], good) -> dict[str, Any]:
    k = sum(1 for r in rows if good(r))
    lo, hi = wilson(k, len(rows))
    return {"count": k, "of": len(rows), "fraction": k / len(rows) if rows else None, "wilson95": [lo, hi]}


def monte_carlo(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Of the runs that completed: the loop closed, within |Fyf| limits, not oscillating, both, and all three (a
    loop that never closed neither saturates nor oscillates: the driver steered alone)."""
    done = [r for r in rows if not r["error"]]
    return {
        "runs": len(rows), "failed": len(rows) - len(done),
        "loop_closed": _fraction(done, lambda r: r["loop_closed"]),
        "within_fyf_limit": _fraction(done, lambda r: r["within_fyf_limit"]),
        "not_oscillating": _fraction(done, lambda r: not r["oscillating"]),
        "within_and_not_oscillating": _fraction(done, lambda r: r["within_fyf_limit"] and not r["oscillating"]),
        "closed_within_and_not_oscillating": _fraction(
            done, lambda r: r["loop_closed"] and r["within_fyf_limit"] and not r["oscillating"]),
    }
