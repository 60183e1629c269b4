"""One clock abstraction for every ECU: an event heap on an integer-nanosecond timeline.

The ECU code only calls :meth:`Clock.now`, :meth:`Clock.call_at` / :meth:`Clock.every` and registers pollers
that drain its transport. :class:`VirtualClock` jumps from event to event (deterministic, faster than real time);
:class:`RealTimeClock` waits for the wall clock (optionally slowed by ``time_scale``) and spends the waiting time
inside the pollers, so frames that arrive between events are handled at their arrival. This is SimPy's
``Environment`` / ``RealtimeEnvironment`` split, reduced to what the ECUs need.

Times are ``int`` nanoseconds so that schedules are exact and reproducible (divide by :data:`NS_PER_S` for
seconds). As in SimPy, :meth:`Clock.peek` says when the next event is due and :meth:`Clock.step` runs it;
:meth:`Clock.run` is the loop over the two.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

from canhil.errors import InputError, LatenessError

NS_PER_S = 1_000_000_000

Poller = Callable[[float], bool]
"""``poll(timeout_s) -> handled``: wait at most ``timeout_s`` for input, handle all that is there, say if any was."""


def ns(t_s: float) -> int:
    """Seconds to integer nanoseconds, rounded to nearest (for configuration values, not for bit times)."""
    return round(t_s * NS_PER_S)


class Event:
    """A scheduled callback (``period`` > 0: it repeats without drift); ``cancel()`` makes the clock skip it.
    Compared by identity."""

    __slots__ = ("time", "priority", "fn", "period", "cancelled")

    def __init__(self, time: int, priority: int, fn: Callable[[], None], period: int = 0,
                 cancelled: bool = False) -> None:
        self.time = time
        self.priority = priority
        self.fn = fn
        self.period = period
        self.cancelled = cancelled

    def cancel(self) -> None:
        self.cancelled = True


class Clock(ABC):
    """Shared event-heap logic; subclasses decide how to pass the time between events."""

    def __init__(self) -> None:
        # (time, priority, sequence, event): tuples compare in C, and the sequence keeps equal instants FIFO
        self._heap: list[tuple[int, int, int, Event]] = []
        self._seq = itertools.count()
        self._pollers: list[Poller] = []
        self._stopped = False

    # -- what ECU code uses -------------------------------------------------------------------------------
    @abstractmethod
    def now(self) -> int:
        """Current time in nanoseconds since the clock started."""

    def call_at(self, t: int, fn: Callable[[], None], priority: int = 0) -> Event:
        """Run ``fn`` at time ``t`` (ns); lower ``priority`` first among events at the same instant."""
        ev = Event(int(t), priority, fn)
        heapq.heappush(self._heap, (ev.time, priority, next(self._seq), ev))
        return ev

    def every(self, period: int, fn: Callable[[], None], offset: int = 0, priority: int = 0) -> Event:
        """Run ``fn`` at ``offset + k·period`` for k = 0, 1, … (no drift); cancel the returned handle to stop."""
        if period <= 0:
            raise InputError(f"task period must be positive, got {period} ns")
        ev = Event(int(offset), priority, fn, int(period))
        heapq.heappush(self._heap, (ev.time, priority, next(self._seq), ev))
        return ev

    def add_poller(self, poll: Poller) -> None:
        self._pollers.append(poll)

    def notify_io(self, sender: Poller | None = None) -> None:  # noqa: B027 - only the virtual clock needs it
        """A transport of this process sent something: a virtual clock polls the others before moving on."""

    def stop(self) -> None:
        """Make :meth:`run` return after the current event, or at once if it has not started yet (a signal
        during the ECU's set-up must not be forgotten when the run begins)."""
        self._stopped = True

    # -- the loop -----------------------------------------------------------------------------------------
    def peek(self) -> int | None:
        """When the next event is due (ns), or None when nothing is scheduled."""
        self._drop_cancelled()
        return self._heap[0][0] if self._heap else None

    def step(self) -> bool:
        """Run the next event at its time (a periodic one is rescheduled first); False when none is scheduled.
        The caller has let the time pass (:meth:`run` does)."""
        self._drop_cancelled()
        heap = self._heap
        if not heap:
            return False
        t, priority, _, ev = heapq.heappop(heap)
        self._reach_event(t, ev.period)
        if ev.period:
            ev.time = t + ev.period
            heapq.heappush(heap, (ev.time, priority, next(self._seq), ev))
        ev.fn()
        return True

    def run(self, until: int | None = None) -> None:
        """Process events in time order until ``until`` (ns), :meth:`stop`, or an empty heap."""
        try:
            self._run(until)
        finally:
            self._stopped = False  # the stop is used up: a later run goes on

    def _run(self, until: int | None) -> None:
        while not self._stopped:
            t_next = self.peek()
            if t_next is None and until is None:
                return
            target = t_next if until is None or (t_next is not None and t_next <= until) else until
            if not self._pass_time_until(target):
                continue  # a poller handled input; it may have scheduled something earlier
            if self._stopped:
                return  # stopped while waiting (a signal): do not run the next event early
            if t_next is None or t_next > target:
                self._set_time(target)
                return
            self.step()

    def _drop_cancelled(self) -> None:
        while self._heap and self._heap[0][3].cancelled:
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

    def _reach_event(self, t: int, period: int) -> None:
        """The loop is about to run an event due at ``t`` (``period`` 0: not periodic)."""
        self._set_time(t)


class VirtualClock(Clock):
    """Deterministic time: jumps to the next event; input already queued is handled at the current instant."""

    def __init__(self, start: int = 0) -> None:
        super().__init__()
        self._now = int(start)
        self._due: list[Poller] | None = None  # pollers that may have input; None: all of them

    def now(self) -> int:
        return self._now

    def notify_io(self, sender: Poller | None = None) -> None:
        if self._due is None:
            return
        for poll in self._pollers:
            if poll != sender and poll not in self._due:
                self._due.append(poll)

    def _pass_time_until(self, t: int) -> bool:
        # In one process nothing arrives unless a transport here sent it, so poll only the transports that
        # may have received something (polling every transport after every event was a third of the run).
        due = self._pollers if self._due is None else self._due
        if not due:
            return True
        self._due = []
        handled = False
        for poll in due:
            handled = poll(0.0) or handled
        return not handled

    def _set_time(self, t: int) -> None:
        if t > self._now:
            self._now = t

    def _reach_event(self, t: int, period: int) -> None:
        if t > self._now:  # inlined, not a call of _set_time: this runs once per event
            self._now = t

    def _run(self, until: int | None) -> None:
        """:meth:`Clock._run` with :meth:`peek`, :meth:`_pass_time_until` and :meth:`step` written out: the same
        steps in the same order, without their calls, which were a tenth of a virtual-time run."""
        heap = self._heap
        pop, replace, seq = heapq.heappop, heapq.heapreplace, self._seq
        while not self._stopped:
            while heap and heap[0][3].cancelled:
                pop(heap)
            if heap:
                t_next = heap[0][0]
                target = t_next if until is None or t_next <= until else until
            elif until is None:
                return
            else:
                t_next, target = None, until
            due = self._pollers if self._due is None else self._due
            if due:
                self._due = []
                handled = False
                for poll in due:
                    handled = poll(0.0) or handled
                if handled:
                    continue  # a poller handled input; it may have scheduled something earlier
            if self._stopped:
                return
            if t_next is None or t_next > target:
                if target > self._now:
                    self._now = target
                return
            t, priority, _, ev = heap[0]
            if t > self._now:
                self._now = t
            if ev.period:  # its next instance replaces it: one pass over the heap instead of a pop and a push
                ev.time = t + ev.period
                replace(heap, (ev.time, priority, next(seq), ev))
            else:
                pop(heap)
            ev.fn()


class RealTimeClock(Clock):
    """Wall-clock time divided by ``time_scale`` (2.0 runs everything half as fast as real time).

    While waiting for the next event the clock sits in the pollers (``recv`` with a timeout), so a frame that
    arrives is handled at once, at the time it arrived. The last ``spin_s`` before an event are busy-polled,
    because blocking waits overshoot: on a virtual machine a 1 ms sleep came back 2 to 80 ms late in about
    1 % of the calls (a thread with a real-time priority spins far less, see :meth:`run_as_fifo`).
    ``busy=True`` (the ECUs' ``--busy-wait``; off by default) never blocks at all: one core per clock, as HIL
    rigs do, for hosts whose sleeps overshoot.

    Every event's lateness (emulated time between when it was due and when it ran) goes to ``on_lateness``;
    a periodic event that ran a whole period late is an overrun. Past ``max_lateness_ns`` the clock raises
    :class:`LatenessError`: a host that cannot keep up would otherwise fall ever further behind, with ever
    more work per event (this is SimPy's ``RealtimeEnvironment(strict=True)``). Waits aim at absolute
    wall-clock deadlines, so the time spent handling input on the way never accumulates as drift.
    """

    POLL_SLICE_S = 0.05
    SPIN_S = 0.0015
    FIFO_SPIN_S = 0.0003  # a SCHED_FIFO thread's timed wait ended within 0.2 ms (p99) on a loaded 2-core host

    def __init__(self, time_scale: float = 1.0, *, origin_ns: int | None = None, busy: bool = False,
                 max_lateness_ns: int | None = None, on_lateness: Callable[[int], None] | None = None) -> None:
        """``origin_ns`` (a ``time.perf_counter_ns()`` value) lets clocks in one process share time zero;
        without it time zero is the first call of :meth:`run`, so the set-up is not counted as lateness."""
        super().__init__()
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise InputError(f"--time-scale must be positive and finite, got {time_scale}")
        if max_lateness_ns is not None and max_lateness_ns <= 0:
            raise InputError(f"the lateness bound must be positive, got {max_lateness_ns} ns")
        self.time_scale = float(time_scale)
        self.busy = busy
        self.spin_s = self.SPIN_S
        self.max_lateness_ns = max_lateness_ns
        self.on_lateness = on_lateness
        self.overruns = 0
        self.worst_lateness_ns = 0
        self._origin_fixed = origin_ns is not None
        self._t0 = time.perf_counter_ns() if origin_ns is None else origin_ns

    def now(self) -> int:
        return int((time.perf_counter_ns() - self._t0) / self.time_scale)

    def run_as_fifo(self, *, throttled: bool) -> None:
        """The thread that runs this clock now has a SCHED_FIFO priority: it preempts every ordinary process, so
        its timed waits end on time and it need spin only the last :attr:`FIFO_SPIN_S` before an event.

        ``throttled``: the kernel limits real-time threads to part of each period (``sched_rt_runtime_us``,
        by default 0.95 s of every second). A real-time thread that never blocks is then stopped for the rest
        of every period, 50 ms at a time, so a busy-waiting clock blocks until that last stretch too."""
        self.spin_s = self.FIFO_SPIN_S
        if throttled:
            self.busy = False

    def wall_deadline_ns(self, t: int) -> int:
        """The ``time.perf_counter_ns()`` value at which emulated time ``t`` is due."""
        return self._t0 + round(t * self.time_scale)

    def run(self, until: int | None = None) -> None:
        if not self._origin_fixed:
            self._t0 = time.perf_counter_ns()
            self._origin_fixed = True
        super().run(until)

    def _pass_time_until(self, t: int) -> bool:
        deadline = self.wall_deadline_ns(t)
        while True:
            remaining = (deadline - time.perf_counter_ns()) / NS_PER_S
            if remaining <= 0:
                return True
            if self.busy or remaining < self.spin_s:
                if self._poll_all(0.0):
                    return False
            elif self._pollers:
                slice_s = min(remaining - self.spin_s, self.POLL_SLICE_S) / len(self._pollers)
                if self._poll_all(slice_s):
                    return False
            else:
                time.sleep(min(remaining - self.spin_s, self.POLL_SLICE_S))
            if self._stopped:
                return True

    def _set_time(self, t: int) -> None:
        pass

    def _reach_event(self, t: int, period: int) -> None:
        late = max(0, self.now() - t)
        if self.on_lateness is not None:
            self.on_lateness(late)
        if late > self.worst_lateness_ns:
            self.worst_lateness_ns = late
        if period and late >= period:
            self.overruns += 1
        if self.max_lateness_ns is not None and late > self.max_lateness_ns:
            raise LatenessError(
                f"real time fell behind: an event ran {late / 1e6:.3g} ms late in emulated time (bound "
                f"{self.max_lateness_ns / 1e6:.3g} ms) at --time-scale {self.time_scale:g}; this host cannot "
                f"keep up at this speed: use a larger --time-scale or --max-lateness")
