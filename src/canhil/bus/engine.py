"""Discrete-event CAN bus: arbitration among the nodes' queues, exact transmission times, error frames.

Time is counted in bit times from 0: ``int``, or :class:`~fractions.Fraction` where a period is not a whole
number of bits, so every run is exact and reproducible to the bit. A frame that starts at ``start`` ends at
``end = start + bits`` (its length includes the 3-bit intermission) and is delivered at ``end``; the bus is
idle from ``end`` and the next arbitration happens at the first instant at or after ``end`` at which some
node has a frame pending. At that instant every node offers one frame (its highest-priority one, or its
oldest with a FIFO queue) and the smallest arbitration key wins.

No library models this (python-can's virtual bus has no timing), hence this module. The pending frames live
in one heap ordered by (arbitration key, queue order); a FIFO node keeps only its oldest frame in the heap.
Errors: each attempt asks the :class:`~canhil.bus.faults.FaultModel` (if any) whether a bit error destroys
it; the transmitter's TEC rises by 8 and every other node's REC by 1, an error-passive transmitter suspends
for 8 bits, a node goes bus-off at TEC 256 (all its frames are lost) and recovers after 128 × 11 recessive
bits.

The loop runs in the compiled core (``canhil._core.Engine``, ``FrameRecord``): a few heap operations per
frame, which in Python cost several times what the bus itself does. Bit times there are 64-bit integers,
and Fractions (or larger integers) go through Python's own arithmetic, so every value is what this module
computed when it was Python. This class validates and names things; the core does the rest.
"""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction
from typing import NamedTuple

from canhil._core import Engine, FrameRecord
from canhil.bus import canfd
from canhil.bus.faults import FaultModel, NodeState
from canhil.bus.frame import Frame, worst_bits
from canhil.bus.units import BitTiming
from canhil.errors import BusError, InputError

__all__ = ["BusEngine", "ErrorFrame", "FrameRecord"]


class ErrorFrame(NamedTuple):
    """A destroyed attempt: the frame's bits up to ``bit``, then error flag, delimiter and intermission. (A
    NamedTuple: immutable, and next to nothing to create at import, where a dataclass costs every start.)"""

    node: str  # the transmitter
    frame: Frame
    start: int | Fraction  # start of frame of the attempt
    bit: int  # position of the erroneous bit, counted from SOF
    end: int | Fraction  # bus idle again


class BusEngine(Engine):
    """One CAN bus. Queue frames at nodes, then :meth:`advance` time to collect the finished ones.

    It counts in nominal bit times; the bit rates and the conversions to seconds live in the
    :class:`~canhil.bus.units.BitTiming` it is given (the :class:`~canhil.bus.session.BusSession`'s).

    From the core: ``queue(node, frame, at, tag=None, *, length="exact") -> FrameRecord`` queues ``frame`` at
    ``node`` at bit time ``at`` (in time order, not before the last advance); ``length="exact"`` charges the
    frame's real length, ``"worst"`` the worst-case stuffed length (for critical-instant checks against the
    response-time analysis). A CAN FD frame's data phase runs at the data bit rate; its time is still counted
    in arbitration bit times (a Fraction where not whole), and an error in it is placed by that count.
    ``advance(until)`` runs the bus up to ``until`` (inclusive) and returns the frames finished by then, in
    end order: arbitration at an instant ``t < until`` is final, at ``t = until`` it waits for the next call,
    since a frame may still be queued at ``until``. ``next_event_time()`` says when :meth:`advance` would next
    finish a frame, an error frame or a bus-off recovery, given what is queued now (None: nothing will happen).
    ``backlog`` counts the frames queued and not yet finished (it grows without bound on an overloaded bus);
    ``error_frames`` and ``bus_offs`` (per node) count what happened; ``faults`` may be set at any time.
    """

    __slots__ = ()

    def __init__(
        self,
        timing: BitTiming,
        *,
        faults: FaultModel | None = None,
        on_error: Callable[[ErrorFrame], None] | None = None,
    ) -> None:
        super().__init__(timing, faults, on_error, canfd.FdFrame, Fraction, ErrorFrame, InputError, BusError)

    # -- set-up and queries -------------------------------------------------------------------------------
    def add_node(self, name: str, queue: str = "priority", *, retry_limit: int | None = None) -> None:
        """A node with a priority-ordered or FIFO transmit queue; ``retry_limit=0`` is one-shot mode."""
        if name in self.nodes:
            raise BusError(f"node {name!r} is already on the bus")
        if queue not in ("priority", "fifo"):
            raise InputError(f"queue must be 'priority' or 'fifo', got {queue!r}")
        if retry_limit is not None and retry_limit < 0:
            raise InputError(f"retry limit must be >= 0, got {retry_limit}")
        self._add_node(name, queue == "fifo", -1 if retry_limit is None else retry_limit)

    @property
    def nodes(self) -> list[str]:
        return self._node_names()

    def node_state(self, name: str) -> NodeState:
        """TEC, REC and state of a node as of the last :meth:`advance` bound."""
        return NodeState.of(*self._counters(name))

    # -- called by the core ---------------------------------------------------------------------------------
    def _no_node(self, name: str) -> None:
        raise BusError(f"no node {name!r} on the bus (known: {', '.join(self.nodes) or 'none'})")

    def _charge(self, frame: Frame | canfd.FdFrame, length: str) -> tuple[int | Fraction, int]:
        """(bus time, arbitration key) of a CAN FD frame or of a worst-case length (the core does the rest)."""
        if type(frame) is canfd.FdFrame and length in ("exact", "worst"):
            phases = (
                canfd.phase_bits(frame)
                if length == "exact"
                else canfd.worst_phase_bits(frame.extended, len(frame.data), frame.brs)
            )
            rate, data_rate = self.timing.bitrate, self.timing.data_bitrate
            if phases[1] and data_rate is not None and data_rate < rate:
                raise InputError(f"data bit rate {data_rate} is below the arbitration bit rate {rate}")
            return canfd.duration(phases, rate, data_rate), frame.arbitration_key
        if length == "worst":
            return worst_bits(frame), frame.arbitration_key
        raise InputError(f"length must be 'exact' or 'worst', got {length!r}")
