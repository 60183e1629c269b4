"""One clock abstraction for every ECU: an event heap on an integer-nanosecond timeline.

The ECU code only calls :meth:`Clock.now`, :meth:`Clock.call_at` / :meth:`Clock.every` and registers pollers
that drain its transport. :class:`VirtualClock` jumps from event to event (deterministic, faster than real time);
:class:`RealTimeClock` waits for the wall clock (optionally slowed by ``time_scale``) and spends the waiting time
inside the pollers, so frames that arrive between events are handled at their arrival. This is SimPy's
``Environment`` / ``RealtimeEnvironment`` split, reduced to what the ECUs need.

Times are ``int`` nanoseconds so that schedules are exact and reproducible; ``seconds(t)`` converts for display.
"""

from __future__ import annotations

import heapq
import itertools
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

from canhil.errors import InputError

NS_PER_S = 1_000_000_000

Poller = Callable[[float], bool]
"""``poll(timeout_s) -> handled``: wait at most ``timeout_s`` for input, handle all that is there, say if any was."""


def seconds(t_ns: int) -> float:
    return t_ns / NS_PER_S


def ns(t_s: float) -> int:
    """Seconds to integer nanoseconds, rounded to nearest (for configuration values, not for bit times)."""
    return round(t_s * NS_PER_S)


@dataclass(order=True)
class Event:
    """A scheduled callback; ``cancel()`` makes the clock skip it."""

    time: int
    priority: int
    seq: int
    fn: Callable[[], None] = field(compare=False)
    cancelled: bool = field(default=False, compare=False)

    def cancel(self) -> None:
        self.cancelled = True


class Clock(ABC):
    """Shared event-heap logic; subclasses decide how to pass the time between events."""

    def __init__(self) -> None:
        self._heap: list[Event] = []
        self._seq = itertools.count()
        self._pollers: list[Poller] = []
        self._stopped = False

    # -- what ECU code uses -------------------------------------------------------------------------------
    @abstractmethod
    def now(self) -> int:
        """Current time in nanoseconds since the clock started."""

    def call_at(self, t: int, fn: Callable[[], None], priority: int = 0) -> Event:
        """Run ``fn`` at time ``t`` (ns); lower ``priority`` first among events at the same instant."""
        ev = Event(int(t), priority, next(self._seq), fn)
        heapq.heappush(self._heap, ev)
        return ev

    def call_later(self, delay: int, fn: Callable[[], None], priority: int = 0) -> Event:
        return self.call_at(self.now() + int(delay), fn, priority)

    def every(self, period: int, fn: Callable[[], None], offset: int = 0, priority: int = 0) -> Event:
        """Run ``fn`` at ``offset + k·period`` for k = 0, 1, … (no drift); cancel the returned handle to stop."""
        if period <= 0:
            raise InputError(f"task period must be positive, got {period} ns")
        handle = Event(offset, priority, -1, fn)

        def fire(k: int) -> None:
            if handle.cancelled:
                return
            fn()
            self.call_at(offset + (k + 1) * period, lambda: fire(k + 1), priority)

        self.call_at(offset, lambda: fire(0), priority)
        return handle

    def add_poller(self, poll: Poller) -> None:
        self._pollers.append(poll)

    def notify_io(self) -> None:  # noqa: B027 - a hook: only the virtual clock needs to know
        """A transport of this process sent something: a virtual clock polls again before moving on."""

    def stop(self) -> None:
        """Make :meth:`run` return after the current event."""
        self._stopped = True

    @property
    def stopped(self) -> bool:
        return self._stopped

    # -- the loop -----------------------------------------------------------------------------------------
    def run(self, until: int | None = None) -> None:
        """Process events in time order until ``until`` (ns), :meth:`stop`, or an empty heap."""
        self._stopped = False
        while not self._stopped:
            self._drop_cancelled()
            t_next = self._heap[0].time if self._heap else None
            if t_next is None and until is None:
                return
            target = t_next if until is None or (t_next is not None and t_next <= until) else until
            if not self._pass_time_until(target):
                continue  # a poller handled input; it may have scheduled something earlier
            if t_next is None or t_next > target:
                self._set_time(target)
                return
            ev = heapq.heappop(self._heap)
            self._set_time(ev.time)
            ev.fn()

    def _drop_cancelled(self) -> None:
        while self._heap and self._heap[0].cancelled:
            heapq.heappop(self._heap)

    def _poll_all(self, timeout: float) -> bool:
        handled = False
        for poll in self._pollers:
            handled = poll(timeout) or handled
        return handled

    @abstractmethod
    def _pass_time_until(self, t: int) -> bool:
        """Let time pass up to ``t``; return False early if input was handled on the way."""

    @abstractmethod
    def _set_time(self, t: int) -> None:
        """Called when the loop reaches ``t`` (virtual clocks jump; real clocks are already there)."""


class VirtualClock(Clock):
    """Deterministic time: jumps to the next event; input already queued is handled at the current instant."""

    def __init__(self, start: int = 0) -> None:
        super().__init__()
        self._now = int(start)
        self._io = True  # something may be waiting in a transport

    def now(self) -> int:
        return self._now

    def notify_io(self) -> None:
        self._io = True

    def _pass_time_until(self, t: int) -> bool:
        # In one process nothing arrives unless a transport here sent it, so poll only after a send
        # (polling every transport after every event was a third of the run time).
        if not self._io:
            return True
        self._io = False
        return not self._poll_all(0.0)

    def _set_time(self, t: int) -> None:
        if t > self._now:
            self._now = t


class RealTimeClock(Clock):
    """Wall-clock time divided by ``time_scale`` (2.0 runs everything half as fast as real time).

    While waiting for the next event the clock sits in the pollers (``recv`` with a timeout), so a frame that
    arrives is handled at once, at the time it arrived.
    """

    POLL_SLICE_S = 0.05
    SPIN_S = 0.0015  # the last stretch is busy-polled: OS sleeps overshoot by ~100 µs or more

    def __init__(self, time_scale: float = 1.0, *, origin_ns: int | None = None) -> None:
        """``origin_ns`` (a ``time.perf_counter_ns()`` value) lets clocks in one process share time zero."""
        super().__init__()
        if not time_scale > 0:
            raise InputError(f"--time-scale must be positive, got {time_scale}")
        self.time_scale = float(time_scale)
        self._t0 = time.perf_counter_ns() if origin_ns is None else origin_ns

    def now(self) -> int:
        return int((time.perf_counter_ns() - self._t0) / self.time_scale)

    def wall_delay_s(self, t: int) -> float:
        """Wall-clock seconds from now until emulated time ``t``."""
        return (t - self.now()) * self.time_scale / NS_PER_S

    def _pass_time_until(self, t: int) -> bool:
        while True:
            remaining = self.wall_delay_s(t)
            if remaining <= 0:
                return True
            if remaining < self.SPIN_S:
                if self._poll_all(0.0):
                    return False
                time.sleep(0)  # let other threads (another ECU in this process) run while spinning
            elif self._pollers:
                slice_s = min(remaining - self.SPIN_S, self.POLL_SLICE_S) / len(self._pollers)
                if self._poll_all(slice_s):
                    return False
            else:
                time.sleep(min(remaining - self.SPIN_S, self.POLL_SLICE_S))
            if self._stopped:
                return True

    def _set_time(self, t: int) -> None:
        pass
