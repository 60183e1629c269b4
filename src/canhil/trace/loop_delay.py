"""The loop delay: from the instant a sensor frame was sampled to the command computed from it taking effect.

The vehicle ECU sends ``SampleTime`` (the sampling instant in whole milliseconds modulo the wrap) in
VDM_Sensors; the controller echoes it in ``LCC_Command.EchoSampleTime``. A command's delay is the instant it
took effect minus the sampling instant of the latest sensor frame, at or before the command, with the
``SampleTime`` it echoes. The vehicle ECU knows that instant exactly; a reader of a trace recovers it from the
sensor frame's timestamp with :func:`sample_instant`. This one routine serves the ECU's run metrics, the
paper's trace check and the trace review, so all three count the same delays; :class:`NewestSample` is its
counterpart for a network whose command has no echo; and :func:`delay_figures` gives the figures of delays read
from a trace by the same streaming statistic (whole nanoseconds, nearest-rank median and p99 of
:func:`canhil.bus.stats.delay_summary`) as the vehicle ECU's, so a run and the review of its trace report the
same numbers.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from typing import Any, Generic, TypeVar

from canhil.bus.stats import ResponseStats, delay_summary

T = TypeVar("T", int, float)


class LoopDelay(Generic[T]):
    """Streaming matcher of applied commands to the sensor samples they echo (memory: one entry per value).

    Feed, in time order, :meth:`sensor` for every sensor frame and :meth:`command` for every command that was
    applied (its ``CtrlStatus`` is ``applied``); instants are in any one unit (ns as ``int``, s as ``float``).
    A command whose echo matches no sensor frame within one wrap before it counts as :attr:`unmatched`.
    """

    def __init__(self, wrap: T) -> None:
        self.wrap = wrap  # the span of SampleTime in the instants' unit (256 ms)
        self._instants: dict[int, T] = {}
        self.unmatched = 0

    def sensor(self, sample_time: int, instant: T) -> None:
        """A sensor frame with ``SampleTime`` = ``sample_time`` was sampled at ``instant``."""
        self._instants[sample_time] = instant

    def command(self, echo: int, instant: T) -> T | None:
        """An applied command echoing ``echo`` took effect at ``instant``: its delay, or None if unmatched."""
        sampled = self._instants.get(echo)
        if sampled is None or not 0 <= instant - sampled < self.wrap:
            self.unmatched += 1
            return None
        return instant - sampled


def sample_instant(t: float, sample_time: int, wrap_ms: int, offset: float = 0.0) -> float:
    """Start of the latest millisecond at or before ``t`` (log time, s) whose ECU millisecond (log time minus
    ``offset``) modulo ``wrap_ms`` is ``sample_time``: the sampling instant of a sensor frame logged at ``t``."""
    m = math.floor((t - offset) * 1000 + 1e-6)
    return offset + (m - (m - sample_time) % wrap_ms) / 1000


class NewestSample(Generic[T]):
    """The loop delay on a network whose command echoes no sample: from the sampling instant of the newest
    sensor frame delivered to the controller before the command was sent, to the command taking effect.

    That is the sample a controller that uses its newest data computed the command from. Feed, in time order,
    :meth:`sensor` for every sensor frame delivered and :meth:`command` for every applied command. The vehicle
    ECU knows when it sent each command (it arrived then) exactly; a reader of a trace knows only when the frame
    started (its end minus its length), which is the same or later. Memory: the last :data:`KEPT` sensor
    frames at most (a command still on its way after that many sensor periods finds none and is unmatched).
    """

    KEPT = 256

    def __init__(self) -> None:
        self._delivered: deque[tuple[T, T]] = deque(maxlen=self.KEPT)  # (delivered, sampled), not yet superseded
        self.unmatched = 0

    def sensor(self, sampled: T, delivered: T) -> None:
        """A sensor frame sampled at ``sampled`` reached the controller at ``delivered``."""
        self._delivered.append((delivered, sampled))

    def command(self, sent: T, instant: T) -> T | None:
        """A command sent at ``sent`` took effect at ``instant``: its delay, or None if no sensor frame had been
        delivered before it was sent."""
        frames = self._delivered
        while len(frames) > 1 and frames[1][0] <= sent:  # a newer frame was there too: the older is done with
            frames.popleft()
        if not frames or frames[0][0] > sent:
            self.unmatched += 1
            return None
        return instant - frames[0][1]


def delay_figures(delays_s: Iterable[float]) -> dict[str, Any]:
    """count, min_s, median_s, p99_s, max_s, mean_s of loop delays in seconds, counted as the vehicle ECU counts
    them: in whole nanoseconds (a trace's microsecond timestamps lose nothing) in a :class:`ResponseStats`."""
    stats = ResponseStats()
    for d in delays_s:
        stats.add(round(d * 1e9))
    return delay_summary(stats)
