"""What the view's server keeps of a run, in memory that does not grow with the run's length.

Each series (the 10 ms rows of the tap, the loop delays of the commands) is held twice: the most recent
:data:`RECENT` points at full resolution in a ring, and the whole run decimated to at most :data:`HISTORY`
points (every ``stride``-th point; when it is full every other point goes and the stride doubles, so the
history always spans the run evenly). The loop delays are also counted, every one of them, in a histogram of
fixed bins. A reader asks for the points after the last one it has (``since``): from the ring when they are
still there, else the history's points after it and then the ring.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from canhil.view.link import unpack

RECENT = 6000  # points: a minute of 10 ms rows at full resolution
HISTORY = 4000  # points over the whole run, however long
MAX_ANSWER = RECENT + HISTORY  # the most one answer carries
HISTOGRAM_BINS = 60

# the columns of a tap row, in order (SI units; the page converts)
ROW = ("t", "r", "r_ref", "fyf_demand", "fyf", "steer_request", "steer_cmd", "steer_actual", "status",
       "bus_load", "e2e_rejected", "secoc_rejected")
DELAY = ("t", "delay_s")


class Series:
    """One series: numbered points (tuples of ``columns``), a full-resolution ring and a decimated history."""

    def __init__(self, columns: tuple[str, ...], recent: int = RECENT, history: int = HISTORY) -> None:
        self.columns = columns
        self.count = 0  # points seen; the next point's number
        self._recent: deque[tuple[int, tuple]] = deque(maxlen=recent)
        self._history: list[tuple[int, tuple]] = []
        self._history_max = history
        self.stride = 1

    def add(self, point: tuple) -> None:
        n = self.count
        self.count = n + 1
        self._recent.append((n, point))
        if n % self.stride == 0:
            self._history.append((n, point))
            if len(self._history) > self._history_max:
                self._history = self._history[::2]
                self.stride *= 2

    def held(self) -> int:
        """Points in memory (bounded: ring + history)."""
        return len(self._recent) + len(self._history)

    def since(self, after: int) -> list[tuple[int, tuple]]:
        """The points numbered above ``after`` (-1: from the start), decimated where the ring no longer holds
        them."""
        recent = self._recent
        if not recent or recent[-1][0] <= after:
            return []
        first = recent[0][0]
        if after + 1 >= first:
            return [p for p in recent if p[0] > after][-MAX_ANSWER:]
        older = [p for p in self._history if after < p[0] < first]
        return older + list(recent)

    def columnar(self, after: int) -> dict[str, Any]:
        """:meth:`since` as columns (what the page and ``/api/series`` get), with the last number."""
        points = self.since(after)
        cols: dict[str, Any] = {c: [p[1][i] for p in points] for i, c in enumerate(self.columns)}
        return {"last": points[-1][0] if points else after, "count": self.count, "columns": cols}


class Histogram:
    """Every loop delay, counted in :data:`HISTOGRAM_BINS` bins of equal width up to ``top_s`` and one above."""

    def __init__(self, top_s: float, bins: int = HISTOGRAM_BINS) -> None:
        self.top_s = top_s
        self.width = top_s / bins
        self.counts = [0] * (bins + 1)

    def add(self, value_s: float) -> None:
        i = int(value_s / self.width) if value_s >= 0 else 0
        self.counts[min(i, len(self.counts) - 1)] += 1

    def to_dict(self) -> dict[str, Any]:
        n = len(self.counts) - 1
        return {"edges_s": [i * self.width for i in range(n + 1)], "counts": self.counts[:n],
                "above": self.counts[n], "top_s": self.top_s}


def _rows(given: Any, width: int) -> Any:
    """Rows packed by the loop (:func:`canhil.view.link.pack`), or a JSON list of rows (a script's)."""
    return unpack(given, width) if isinstance(given, str) else given


class RunStore:
    """Everything the server knows of one run: its description, its series, its summary so far."""

    def __init__(self) -> None:
        self.meta: dict[str, Any] = {}
        self.rows = Series(ROW)
        self.delays = Series(DELAY)
        self.histogram: Histogram | None = None
        self.summary: dict[str, Any] = {}
        self.final = False  # the summary is the run's own, printed at its end
        self.actions: list[dict[str, Any]] = []
        self.errors: deque[str] = deque(maxlen=20)
        self.paused = False
        self.dropped = 0  # rows the loop could not hand over (its backlog was full)
        self.bad_lines = 0

    def take(self, msg: dict[str, Any]) -> None:
        """One message of the loop (see :class:`canhil.view.tap.ViewTap`)."""
        if "meta" in msg:
            self.meta = msg["meta"]
            bound = self.meta.get("delay_bound_s") or 0.0
            self.histogram = Histogram(max(1.5 * bound, 0.02))
        for row in _rows(msg.get("rows", ()), len(ROW)):
            if len(row) == len(ROW):
                self.rows.add(tuple(row))
        for point in _rows(msg.get("delays", ()), len(DELAY)):
            if len(point) == len(DELAY):
                self.delays.add(tuple(point))
                if self.histogram is None:
                    self.histogram = Histogram(0.02)
                if point[1] is not None:
                    self.histogram.add(point[1])
        if "summary" in msg and not self.final:
            self.summary = msg["summary"]
        if "final" in msg:
            self.summary, self.final = msg["final"], True
        if "action" in msg:
            self.actions.append(msg["action"])
            del self.actions[:-200]
        if "error" in msg:
            self.errors.append(str(msg["error"]))
        if "paused" in msg:
            self.paused = bool(msg["paused"])
        if "dropped" in msg:
            self.dropped = int(msg["dropped"])

    def state(self) -> dict[str, Any]:
        """What the page shows beside the plots: the run, its state and the actions taken."""
        return {"meta": self.meta, "final": self.final, "paused": self.paused, "actions": self.actions,
                "errors": list(self.errors), "dropped": self.dropped,
                "histogram": self.histogram.to_dict() if self.histogram is not None else None,
                "rows": self.rows.count, "delays": self.delays.count}
