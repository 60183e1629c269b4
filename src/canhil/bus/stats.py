"""Bus statistics that keep flat memory however long the run: response times, load per window, frame counts.

Values are counted in integer (or Fraction) *ticks* of ``tick_s`` seconds: bit times for the bus
(``tick_s = Fraction(1, bitrate)``), nanoseconds for clock-based callers. Nothing keeps one entry per frame.

The accumulators (``canhil._core.Response`` and ``Load``, the bases of :class:`ResponseStats` and
:class:`LoadMeter`) and the monitor's loop over the finished frames (``canhil._core.tally``) are compiled:
counting a frame in Python cost as much as arbitrating it. Their arithmetic is exact, as here.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import TYPE_CHECKING, Any

from canhil._core import Load, Response, tally
from canhil.bus.units import BitTiming, bit_time, exact
from canhil.errors import InputError

if TYPE_CHECKING:
    from canhil.bus.engine import ErrorFrame, FrameRecord

Ticks = int | Fraction
MAX_TICKS = 2**63  # 292 years of nanoseconds, a million years of bit times at 250 kbit/s


class ResponseStats(Response):
    """Streaming response-time statistics: exact count/min/mean/max, p99 from a fixed-memory histogram.

    Histogram: 1-tick bins up to 2048 ticks, then log-linear bins whose width is below 0.1 % of their value
    (an HDR histogram with 11 significant bits) in arrays of fixed size: 16 KiB for the first 2048 ticks and
    8 KiB per power of two in use, whatever the number of samples; an array is allocated the first time a
    value falls in its range and never grows. A percentile is reported as the upper edge of its bin, clipped
    to the maximum: never below the true value, and above it by at most 1 tick (one bit time on the bus) or
    0.1 %, whichever is larger. Fractional ticks are binned by their ceiling. ``count``, ``total``, ``min``
    and ``max`` (None when empty) come from the compiled accumulator.
    """

    __slots__ = ("tick_s",)

    def __init__(self, tick_s: Fraction | int = Fraction(1, 10**9)) -> None:
        super().__init__()
        self.tick_s = Fraction(tick_s)

    def add(self, ticks: Ticks) -> None:
        if ticks < 0:
            raise InputError(f"negative response time {ticks}")
        if ticks >= MAX_TICKS:
            raise InputError(f"response time of {ticks} ticks is beyond what the histogram counts (2**63)")
        self._add(ticks)

    def add_seconds(self, seconds: float | Fraction) -> None:
        """Add a value in seconds (rounded up to a whole tick; a float is read as the decimal it prints as)."""
        self.add(math.ceil(exact(seconds, "response time") / self.tick_s))

    @property
    def histogram_bins(self) -> int:
        """Histogram bins allocated (bounded: see the class docstring)."""
        return self._bins

    @property
    def mean(self) -> Fraction | None:
        return None if not self.count else Fraction(self.total) / self.count

    def percentile(self, p: float) -> Ticks | None:
        """Nearest-rank percentile (0 < p <= 100): the smallest bin edge with at least p % of samples."""
        if not self.count:
            return None
        rank = max(1, math.ceil(exact(p, "percentile") / 100 * self.count))
        seen = 0
        for count, upper in self._upper_edges():
            seen += count
            if seen >= rank:
                return min(upper, self.max)
        return self.max

    def summary(self) -> dict[str, float | int | None]:
        """count, min_s, mean_s, p99_s, max_s (seconds as floats; None when empty)."""

        def sec(v: Ticks | Fraction | None) -> float | None:
            return None if v is None else float(v * self.tick_s)

        return {
            "count": self.count,
            "min_s": sec(self.min),
            "mean_s": sec(self.mean),
            "p99_s": sec(self.percentile(99)),
            "max_s": sec(self.max),
        }


def delay_summary(stats: ResponseStats) -> dict[str, float | int | None]:
    """count, min_s, median_s, p99_s, max_s, mean_s of a streaming delay statistic: the one definition of a
    loop delay's median and p99 (nearest rank, as :meth:`ResponseStats.percentile` reports it), whoever counts
    the delays (the vehicle ECU while it runs, the trace review and the paper from a trace)."""
    out = stats.summary()
    median = stats.percentile(50)
    out["median_s"] = None if median is None else float(median * stats.tick_s)
    return out


MIN_LOAD_WINDOW_S = Fraction(1, 1_000_000)  # 1 µs: shorter windows than any frame say nothing more


class LoadMeter(Load):
    """Busy bits per fixed window (exact), so bus load per window and its peak.

    An interval that straddles a window boundary is split at it. Frames count with their intermission, as
    can-utils ``canbusload`` does; error frames count too. Windows are kept sparsely (a dict of the windows
    that saw traffic), so memory follows the traffic, not the time span: two frames a billion seconds apart
    cost two entries. The peak is taken over windows the observation covers completely; a partial window
    (a run's last milliseconds, a log's first frame) would otherwise report the load of a fraction of it.
    ``add(start, end)`` (the bus was busy from bit time ``start`` to ``end``), ``window_bits`` and ``busy``
    come from the compiled accumulator.
    """

    def __init__(self, timing: BitTiming, window_s: float | Fraction = 1.0) -> None:
        window = exact(window_s, "load window")
        if window < MIN_LOAD_WINDOW_S:
            raise InputError(f"load window must be at least 1 µs, got {window_s}")
        super().__init__(bit_time(window * timing.bitrate))  # an int when whole: Fraction arithmetic is slow

    def windows(self, until: Ticks) -> list[Fraction]:
        """Load (0..1) of every window up to bit time ``until``; a last partial window counts its own length."""
        n = math.ceil(until / self.window_bits) if until > 0 else 0
        loads = []
        for i in range(n):
            length = min(self.window_bits, until - i * self.window_bits)
            loads.append(Fraction(self._windows.get(i, 0)) / length)
        return loads

    def window_load(self, index: int) -> float:
        """Load (0..1) of window ``index`` (a live view's reading of the last complete window)."""
        return self._windows.get(index, 0) / self.window_bits

    def busy_windows(self) -> list[tuple[int, Ticks]]:
        """(window index, busy bits) of the windows that saw traffic, in time order."""
        return sorted(self._windows.items())

    def mean(self, until: Ticks, begin: Ticks = 0) -> Fraction:
        return Fraction(self.busy) / (until - begin) if until > begin else Fraction(0)

    def peak_window(self, until: Ticks, begin: Ticks = 0) -> tuple[Fraction, int | None]:
        """(load, window index) of the busiest window lying completely in ``[begin, until]``; when no window
        does (an observation shorter than a window), the mean over the observation and None."""
        w = self.window_bits
        first, stop = math.ceil(begin / w), math.floor(until / w)  # windows first .. stop-1 are covered
        if stop <= first:
            return self.mean(until, begin), None
        busy, index = max(((b, i) for i, b in self._windows.items() if first <= i < stop), default=(0, first))
        return Fraction(busy) / w, index

    def peak(self, until: Ticks, begin: Ticks = 0) -> Fraction:
        return self.peak_window(until, begin)[0]


class FrameCounter:
    """Frames by kind: ``data``, ``remote``, ``error``."""

    KINDS = ("data", "remote", "error")

    def __init__(self) -> None:
        self.counts = dict.fromkeys(self.KINDS, 0)

    def add(self, kind: str) -> None:
        self.counts[kind] += 1

    def per_second(self, duration_s: float | Fraction) -> dict[str, float]:
        d = float(duration_s)
        return {k: (v / d if d > 0 else 0.0) for k, v in self.counts.items()}


class _MessageStats:
    """One message's response times and lost frames, with its arbitration key to list it by priority. Never
    compared or printed."""

    __slots__ = ("key", "response", "lost")

    def __init__(self, key: int, response: ResponseStats, lost: int = 0) -> None:
        self.key = key  # arbitration key: messages are listed in priority order
        self.response = response
        self.lost = lost


class BusMonitor:
    """Per-message response times and losses, bus load and frame rates of one emulated bus.

    Feed it every finished :class:`~canhil.bus.engine.FrameRecord` and every error frame; memory grows with
    the number of distinct messages and load windows, never with the number of frames.
    """

    def __init__(self, timing: BitTiming, window_s: float | Fraction = 1.0) -> None:
        self.timing = timing
        self.load = LoadMeter(timing, window_s)
        self.counter = FrameCounter()
        self.messages: dict[str, _MessageStats] = {}

    def frames(self, records: list[FrameRecord]) -> list[FrameRecord]:
        """Count finished records, delivered or lost, each under its message (see :meth:`_message_for`); the
        delivered ones, in order."""
        return tally(self, records)

    def _message_for(self, rec: FrameRecord) -> _MessageStats:
        """The statistics of a record's message (created the first time): named by its tag if a string, else
        by its tag's ``name``, else by its candump ID. Asked for by the core when the tag is no known name."""
        tag = rec.tag
        name = tag if isinstance(tag, str) else getattr(tag, "name", None)
        if name is None:
            name = rec.frame.candump().split("#")[0]
        stats = self.messages.get(name)
        if stats is None:
            stats = self.messages[name] = _MessageStats(rec.key, ResponseStats(self.timing.bit_s))
        return stats

    def error(self, err: ErrorFrame) -> None:
        self.load.add(err.start, err.end)
        self.counter.add("error")

    def summary(self, until: Ticks, *, windows: bool = True) -> dict[str, Any]:
        """Field names as ``canhil bus simulate --json`` prints them; ``until`` is the run's end in bit times.
        ``windows=False`` leaves out the load of every window and the peak over them (``peak`` None): both cost
        time in proportion to the run's length, too much for a summary taken again and again while it runs."""
        duration_s = self.timing.to_seconds(until)
        messages = [
            {"name": name, **s.response.summary(), "lost": s.lost}
            for name, s in sorted(self.messages.items(), key=lambda item: item[1].key)
        ]
        return {
            "duration_s": float(duration_s),
            "messages": messages,
            "bus_load": {
                "window_s": float(self.timing.to_seconds(self.load.window_bits)),
                "mean": float(self.load.mean(until)),
                "peak": float(self.load.peak(until)) if windows else None,
                "windows": [float(w) for w in self.load.windows(until)] if windows else [],
            },
            "frames_per_s": self.counter.per_second(duration_s),
            "error_frames": self.counter.counts["error"],
        }
