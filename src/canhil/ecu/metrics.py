"""What a run measures, in memory that does not grow with the run's length.

The summary's field names are the public contract of every run's JSON (``canhil sim``, ``canhil run``, the
vehicle ECU): ``rms_yaw_error_deg_s``, ``max_abs_fyf_n``, ``saturated_fraction``, ``loop_delay_s``, ``frames``,
``e2e_errors``, ``fallback_events``.
"""

from __future__ import annotations

import math
from collections import Counter
from fractions import Fraction
from typing import Any

from canhil.bus.stats import LoadMeter, ResponseStats

RAD2DEG = 180.0 / math.pi


class RunMetrics:
    """Streaming accumulators over the 1 ms plant grid, the frames on the bus and the received commands."""

    def __init__(self, u_max: float, bitrate: int, load_window_s: float = 0.1) -> None:
        self.bitrate = bitrate
        self.u_max = u_max
        self._n = 0
        self._sq_err = 0.0
        self.peak = {"yaw_error_deg_s": 0.0, "vy_m_s": 0.0, "ay_m_s2": 0.0, "fyf_n": 0.0}
        self._commands = 0
        self._saturated = 0
        self._max_demand = 0.0
        self.frames: Counter[str] = Counter()
        self.lost: Counter[str] = Counter()
        self.response: dict[str, ResponseStats] = {}
        self.load = LoadMeter(bitrate, load_window_s)
        self.e2e: Counter[tuple[str, str]] = Counter()
        self.fallbacks = 0  # the vehicle went back to the driver's steering
        self.error_frames = 0

    def sample(self, out: Any, r_ref: float) -> None:
        err = (out.r - r_ref) * RAD2DEG
        self._n += 1
        self._sq_err += err * err
        pk = self.peak
        pk["yaw_error_deg_s"] = max(pk["yaw_error_deg_s"], abs(err))
        pk["vy_m_s"] = max(pk["vy_m_s"], abs(out.vy))
        pk["ay_m_s2"] = max(pk["ay_m_s2"], abs(out.ay))
        pk["fyf_n"] = max(pk["fyf_n"], abs(out.fyf))

    def command(self, fyf_demand: float, saturated: bool) -> None:
        self._commands += 1
        self._saturated += bool(saturated)
        self._max_demand = max(self._max_demand, abs(fyf_demand))

    def frame_done(self, name: str, rec: Any, bitrate: int) -> None:
        if rec.lost:
            self.lost[name] += 1
            return
        self.frames[name] += 1
        self.load.add(rec.start, rec.end)
        stats = self.response.get(name)
        if stats is None:
            stats = self.response[name] = ResponseStats(Fraction(1, bitrate))
        stats.add(rec.end - rec.queued)

    def e2e_error(self, message: str, kind: str) -> None:
        self.e2e[(message, kind)] += 1

    def fallback_event(self) -> None:
        self.fallbacks += 1

    def error_frame(self, start: Any, end: Any) -> None:
        self.error_frames += 1
        self.load.add(start, end)

    def summary(self, until_bits: int) -> dict[str, Any]:
        """Everything measured up to bit time ``until_bits`` (the end of the run)."""
        errors: dict[str, dict[str, int]] = {}
        for (msg, kind), n in sorted(self.e2e.items()):
            errors.setdefault(msg, {})[kind] = n
        return {
            "rms_yaw_error_deg_s": math.sqrt(self._sq_err / self._n) if self._n else 0.0,
            "peak_yaw_error_deg_s": self.peak["yaw_error_deg_s"],
            "max_abs_vy_m_s": self.peak["vy_m_s"],
            "max_abs_ay_m_s2": self.peak["ay_m_s2"],
            "max_abs_fyf_n": self.peak["fyf_n"],
            "max_abs_fyf_demand_n": self._max_demand,
            "u_max_n": self.u_max,
            "commands_applied": self._commands,
            "saturated_fraction": self._saturated / self._commands if self._commands else 0.0,
            "frames": dict(sorted(self.frames.items())),
            "lost_frames": dict(sorted(self.lost.items())),
            "response_s": {k: v.summary() for k, v in sorted(self.response.items())},
            "frames_per_s": {k: n * self.bitrate / until_bits for k, n in sorted(self.frames.items())}
            if until_bits > 0 else {},
            "bus_load": {"window_s": float(self.load.window_bits / self.bitrate),
                         "mean": float(self.load.mean(until_bits)), "peak": float(self.load.peak(until_bits))},
            "e2e_errors": errors,
            "error_frames": self.error_frames,
            "fallback_events": {"vehicle": self.fallbacks},
        }


def delay_summary(stats: ResponseStats) -> dict[str, Any]:
    """count, min_s, median_s, p99_s, max_s, mean_s of a streaming delay statistic."""
    out = stats.summary()
    median = stats.percentile(50)
    out["median_s"] = None if median is None else float(median * stats.tick_s)
    return out
