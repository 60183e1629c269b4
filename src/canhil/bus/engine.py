"""Discrete-event CAN bus: arbitration among the nodes' queues, exact transmission times, error frames.

Time is counted in bit times from 0: ``int``, or :class:`~fractions.Fraction` where a period is not a whole
number of bits, so every run is exact and reproducible to the bit. A frame that starts at ``start`` ends at
``end = start + bits`` (its length includes the 3-bit intermission) and is delivered at ``end``; the bus is
idle from ``end`` and the next arbitration happens at the first instant at or after ``end`` at which some
node has a frame pending. At that instant every node offers one frame (its highest-priority one, or its
oldest with a FIFO queue) and the smallest arbitration key wins.

No library models this (python-can's virtual bus has no timing), hence this module. The pending frames live
in one heap ordered by (arbitration key, queue order); a FIFO node keeps only its oldest frame in the heap.
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction

from canhil.bus import canfd
from canhil.bus.faults import (
    BUS_OFF_LIMIT,
    PASSIVE_LIMIT,
    RECESSIVE_SEQUENCE_BITS,
    RECOVERY_SEQUENCES,
    SUSPEND_BITS,
    FaultModel,
    NodeState,
)
from canhil.bus.frame import Frame, frame_bits, worst_bits
from canhil.bus.units import BitTime, BitTiming
from canhil.errors import BusError, InputError


@dataclass(slots=True)
class FrameRecord:
    """One frame's life on the bus; ``start``/``end`` are those of its successful (last) attempt.

    A lost frame (its node went bus-off, or its retry limit was reached) has ``lost=True`` and ``end`` set to
    the instant it was given up.
    """

    node: str
    frame: Frame | canfd.FdFrame
    queued: BitTime
    start: BitTime | None = None
    end: BitTime | None = None
    retries: int = 0
    lost: bool = False
    tag: object = None
    bits: BitTime = 0

    @property
    def response(self) -> BitTime | None:
        """Queued → end of frame, in bit times (None unless delivered)."""
        return None if self.lost or self.end is None else self.end - self.queued


@dataclass(frozen=True, slots=True)
class ErrorFrame:
    """A destroyed attempt: the frame's bits up to ``bit``, then error flag, delimiter and intermission."""

    node: str  # the transmitter
    frame: Frame
    start: BitTime  # start of frame of the attempt
    bit: int  # position of the erroneous bit, counted from SOF
    end: BitTime  # bus idle again


@dataclass(slots=True, eq=False)
class _Node:
    name: str
    fifo: bool
    retry_limit: int | None
    tec: int = 0
    rec: int = 0
    bus_off: bool = False
    seen: int = 0  # sequences of 11 recessive bits seen while bus-off
    suspended_until: BitTime = 0
    head_queued: bool = False  # FIFO: its oldest frame is in the ready heap
    plain: bool = True  # priority queue and not bus-off: a released frame goes straight into the heap
    waiting: deque = field(default_factory=deque)  # FIFO: frames behind the oldest


# Heap entry: (arbitration key, queue order, record, node); the first two are unique, so records never
# get compared.
_Entry = tuple[int, int, FrameRecord, _Node]


class BusEngine:
    """One CAN bus. Queue frames at nodes, then :meth:`advance` time to collect the finished ones.

    It counts in nominal bit times; the bit rates and the conversions to seconds live in the
    :class:`~canhil.bus.units.BitTiming` it is given (the :class:`~canhil.bus.session.BusSession`'s).
    """

    def __init__(
        self,
        timing: BitTiming,
        *,
        faults: FaultModel | None = None,
        on_error: Callable[[ErrorFrame], None] | None = None,
    ) -> None:
        self.timing = timing  # bit rates, for the length of a CAN FD frame's data phase in nominal bit times
        self.faults = faults
        self.on_error = on_error
        self.error_frames = 0
        self.bus_offs: dict[str, int] = {}  # how often each node went bus-off
        self._nodes: dict[str, _Node] = {}
        self._arrivals: deque[_Entry] = deque()
        self._ready: list[_Entry] = []
        self._seq = 0
        self._free: BitTime = 0  # the bus is idle from here (unless a transmission is under way)
        self._run_start: BitTime = -RECESSIVE_SEQUENCE_BITS  # start of the current run of recessive bits
        self._bound: BitTime = 0
        self._last_at: BitTime = 0
        self._cur: _Entry | None = None
        self._cur_end: BitTime = 0
        self._cur_error: int | None = None
        self._lost: list[FrameRecord] = []  # frames queued at a bus-off node, returned by the next advance()
        self._bus_off: list[_Node] = []
        self._receivers_counting = False  # some node has REC > 0 (skip the per-frame loop otherwise)

    # -- set-up and queries -------------------------------------------------------------------------------
    def add_node(self, name: str, queue: str = "priority", *, retry_limit: int | None = None) -> None:
        """A node with a priority-ordered or FIFO transmit queue; ``retry_limit=0`` is one-shot mode."""
        if name in self._nodes:
            raise BusError(f"node {name!r} is already on the bus")
        if queue not in ("priority", "fifo"):
            raise InputError(f"queue must be 'priority' or 'fifo', got {queue!r}")
        if retry_limit is not None and retry_limit < 0:
            raise InputError(f"retry limit must be >= 0, got {retry_limit}")
        self._nodes[name] = _Node(name, queue == "fifo", retry_limit, plain=queue != "fifo")

    @property
    def nodes(self) -> list[str]:
        return list(self._nodes)

    @property
    def backlog(self) -> int:
        """Frames queued and not yet finished (delivered or lost); grows without bound on an overloaded bus."""
        ready = sum(1 for e in self._ready if not e[2].lost)
        waiting = sum(len(n.waiting) for n in self._nodes.values())
        return len(self._arrivals) + ready + waiting + (self._cur is not None)

    def node_state(self, name: str) -> NodeState:
        """TEC, REC and state of a node as of the last :meth:`advance` bound."""
        node = self._node(name)
        return NodeState.of(node.tec, node.rec, node.bus_off)

    # -- traffic --------------------------------------------------------------------------------------------
    def queue(
        self, node: str, frame: Frame | canfd.FdFrame, at: BitTime, tag: object = None, *, length: str = "exact"
    ) -> FrameRecord:
        """Queue ``frame`` at ``node`` at bit time ``at``.

        ``length="exact"`` charges the frame's real length; ``"worst"`` charges the worst-case stuffed length
        (for critical-instant checks against the response-time analysis). A CAN FD frame's data phase runs at
        the data bit rate; its time is still counted in arbitration bit times (a Fraction where not whole), and
        an error in it is placed by that count.
        """
        n = self._nodes.get(node) or self._node(node)
        if type(at) is not int and not isinstance(at, Fraction):
            raise InputError(f"queue time must be an int or Fraction of bit times (see BitTiming.bits_at), got {at!r}")
        if at < self._last_at or at < self._bound:
            raise BusError(
                f"frames must be queued in time order and not before the last advance(): "
                f"got {at}, last queued {self._last_at}, advanced to {self._bound}"
            )
        if type(frame) is canfd.FdFrame and length in ("exact", "worst"):
            phases = (
                canfd.phase_bits(frame)
                if length == "exact"
                else canfd.worst_phase_bits(frame.extended, len(frame.data), frame.brs)
            )
            rate, data_rate = self.timing.bitrate, self.timing.data_bitrate
            if phases[1] and data_rate is not None and data_rate < rate:
                raise InputError(f"data bit rate {data_rate} is below the arbitration bit rate {rate}")
            bits, key = canfd.duration(phases, rate, data_rate), frame.arbitration_key
        elif length == "exact":
            bits, key = frame_bits(frame)
        elif length == "worst":
            bits, key = worst_bits(frame), frame.arbitration_key
        else:
            raise InputError(f"length must be 'exact' or 'worst', got {length!r}")
        rec = FrameRecord(node, frame, at, None, None, 0, False, tag, bits)
        self._seq += 1
        self._arrivals.append((key, self._seq, rec, n))
        self._last_at = at
        return rec

    def advance(self, until: BitTime) -> list[FrameRecord]:
        """Run the bus up to ``until`` (inclusive) and return the frames finished by then, in end order.

        Arbitration at an instant ``t < until`` is final; at ``t = until`` it waits for the next call, since a
        frame may still be queued at ``until``.
        """
        if type(until) is not int and not isinstance(until, Fraction):
            raise InputError(f"advance() needs an int or Fraction of bit times, got {until!r}")
        if until < self._bound:
            raise BusError(f"cannot advance to {until}: already advanced to {self._bound}")
        done: list[FrameRecord] = []
        while True:
            if self._cur is None:
                plan = self._plan(until)
                if plan is None:
                    break
                self._commit(*plan)
            if self._cur_end > until:
                break
            self._finish(done)
        if self._cur is None and self._bus_off:
            self._recover_due(until)
        self._bound = until
        if self._lost:  # frames queued at a bus-off node, given up when they were queued
            done += [r for r in self._lost if r.end <= until]
            self._lost = [r for r in self._lost if r.end > until]
            done.sort(key=lambda r: r.end)
        return done

    def next_event_time(self) -> BitTime | None:
        """When :meth:`advance` would next finish a frame, an error frame or a bus-off recovery, given what is
        queued now (None: nothing will happen)."""
        if self._cur is not None:
            return self._cur_end
        times = []
        plan = self._plan(None, peek=True)
        if plan is not None:
            t, entry = plan
            heapq.heappush(self._ready, entry)
            times.append(t + self._attempt_bits(entry, consume=False)[0])
        for node in self._bus_off:
            recovery = self._recovery_time(node)
            if plan is None or recovery <= plan[0]:
                times.append(recovery)
        if self._lost:
            times.append(min(r.end for r in self._lost))
        return min(times) if times else None

    # -- internals ---------------------------------------------------------------------------------------
    def _node(self, name: str) -> _Node:
        node = self._nodes.get(name)
        if node is None:
            raise BusError(f"no node {name!r} on the bus (known: {', '.join(self._nodes) or 'none'})")
        return node

    def _plan(self, limit: BitTime | None, *, peek: bool = False) -> tuple[BitTime, _Entry] | None:
        """The next arbitration instant before ``limit`` and its winner (popped from the ready heap)."""
        t = self._free
        arrivals = self._arrivals
        while True:
            if self._bus_off and not peek:
                self._recover_due(t)
            while arrivals and arrivals[0][2].queued <= t:  # at t = limit too: a bus-off node loses it
                entry = arrivals.popleft()
                if entry[3].plain:
                    heapq.heappush(self._ready, entry)
                else:
                    self._release(entry)
            if limit is not None and t >= limit:
                return None
            winner, later = self._pick(t)
            if winner is not None:
                return t, winner
            if arrivals:
                nxt = arrivals[0][2].queued
                later = nxt if later is None or nxt < later else later
            if later is None:
                return None
            t = later

    def _release(self, entry: _Entry) -> None:
        """A queued frame reaches its node's transmit queue (or is lost if the node is bus-off)."""
        rec, node = entry[2], entry[3]
        if node.bus_off:
            if self._recovery_time(node) <= rec.queued:
                self._recover(node)
            else:
                rec.lost, rec.end = True, rec.queued
                self._lost.append(rec)
                return
        if node.fifo and node.head_queued:
            node.waiting.append(entry)
            return
        node.head_queued = True
        heapq.heappush(self._ready, entry)

    def _pick(self, t: BitTime) -> tuple[_Entry | None, BitTime | None]:
        """Pop the winner among frames pending at ``t``; else (None, earliest time one becomes eligible)."""
        heap = self._ready
        if heap:  # the usual case: the best frame is pending and its node may send
            rec, node = heap[0][2], heap[0][3]
            if rec.queued <= t and node.suspended_until <= t and not rec.lost:
                return heapq.heappop(heap), None
        aside: list[_Entry] = []
        winner = None
        while heap:
            entry = heapq.heappop(heap)
            rec, node = entry[2], entry[3]
            if rec.lost:
                continue  # its node went bus-off
            if rec.queued > t or node.suspended_until > t:
                aside.append(entry)
                continue
            winner = entry
            break
        later = None
        for entry in aside:
            heapq.heappush(heap, entry)
            ready_at = max(entry[2].queued, entry[3].suspended_until)
            later = ready_at if later is None or ready_at < later else later
        return winner, later

    def _attempt_bits(self, entry: _Entry, *, consume: bool) -> tuple[int, int | None]:
        """(bus time of the attempt, error bit or None)."""
        rec = entry[2]
        if self.faults is None:
            return rec.bits, None
        decide = self.faults.take if consume else self.faults.peek
        error = decide(rec.node, rec.frame, rec.bits)
        return (rec.bits, None) if error is None else (self.faults.error_frame_bits(error), error)

    def _commit(self, t: BitTime, entry: _Entry) -> None:
        for node in self._bus_off:  # the start of frame ends the run of recessive bits they are counting
            node.seen += (t - self._run_start) // RECESSIVE_SEQUENCE_BITS
        bits, error = (entry[2].bits, None) if self.faults is None else self._attempt_bits(entry, consume=True)
        entry[2].start = t
        self._cur, self._cur_end, self._cur_error = entry, t + bits, error

    def _finish(self, done: list[FrameRecord]) -> None:
        entry, end, error = self._cur, self._cur_end, self._cur_error
        assert entry is not None
        rec, node = entry[2], entry[3]
        self._cur = None
        self._free, self._run_start = end, end - RECESSIVE_SEQUENCE_BITS
        if error is None:
            rec.end = end
            done.append(rec)
            if node.fifo:
                self._settle(entry)
            if node.tec:
                node.tec -= 1
            if self._receivers_counting:
                self._receivers_succeeded(node)
        else:
            self._error(entry, end, error, done)
        if not node.bus_off and (node.tec >= PASSIVE_LIMIT or node.rec >= PASSIVE_LIMIT):
            node.suspended_until = end + SUSPEND_BITS

    def _settle(self, entry: _Entry) -> None:
        """A FIFO node's oldest frame has left: it offers its next one."""
        node = entry[3]
        node.head_queued = bool(node.waiting)
        if node.waiting:
            heapq.heappush(self._ready, node.waiting.popleft())

    def _error(self, entry: _Entry, end: BitTime, error: int, done: list[FrameRecord]) -> None:
        rec, node = entry[2], entry[3]
        rec.retries += 1
        self.error_frames += 1
        if self.on_error is not None:
            self.on_error(ErrorFrame(node.name, rec.frame, rec.start, error, end))
        node.tec += 8
        for other in self._nodes.values():
            if other is not node and not other.bus_off:
                other.rec += 1
        self._receivers_counting = True
        if node.tec >= BUS_OFF_LIMIT:
            self._go_bus_off(entry, end, done)
        elif node.retry_limit is not None and rec.retries > node.retry_limit:
            rec.lost, rec.end = True, end
            done.append(rec)
            if node.fifo:
                self._settle(entry)
        else:
            heapq.heappush(self._ready, entry)  # retransmission re-arbitrates

    def _receivers_succeeded(self, sender: _Node) -> None:
        counting = False
        for node in self._nodes.values():
            if node is not sender and node.rec and not node.bus_off:
                node.rec = PASSIVE_LIMIT - 1 if node.rec >= PASSIVE_LIMIT else node.rec - 1
            counting = counting or node.rec > 0
        self._receivers_counting = counting

    def _go_bus_off(self, current: _Entry, end: BitTime, done: list[FrameRecord]) -> None:
        """The node stops; every frame it still holds is lost (their heap entries are skipped later)."""
        node = current[3]
        node.bus_off, node.seen, node.plain = True, 0, False
        self.bus_offs[node.name] = self.bus_offs.get(node.name, 0) + 1
        held = [current, *(e for e in self._ready if e[3] is node and not e[2].lost), *node.waiting]
        for entry in sorted(held, key=lambda e: e[1]):
            rec = entry[2]
            rec.lost, rec.end = True, end
            done.append(rec)
        node.waiting.clear()
        node.head_queued = False
        self._bus_off.append(node)

    def _recovery_time(self, node: _Node) -> BitTime:
        """When a bus-off node will have seen 128 × 11 recessive bits if the bus stays idle."""
        return self._run_start + RECESSIVE_SEQUENCE_BITS * (RECOVERY_SEQUENCES - node.seen)

    def _recover_due(self, t: BitTime) -> None:
        for node in [n for n in self._bus_off if self._recovery_time(n) <= t]:
            self._recover(node)

    def _recover(self, node: _Node) -> None:
        node.bus_off, node.tec, node.rec, node.seen, node.plain = False, 0, 0, 0, not node.fifo
        node.suspended_until = 0
        self._bus_off.remove(node)
