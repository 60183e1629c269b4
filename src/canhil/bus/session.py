"""One emulated bus as a whole: bit timing, arbitration engine, restbus, faults, monitor and wire observers.

The vehicle ECU and ``canhil bus simulate`` both run a bus through this class, so the bus is wired in one
place: the bit rate lives in one :class:`~canhil.bus.units.BitTiming`, the restbus comes from the DBC by one
rule (:func:`restbus_for_preset`), and every finished frame and error frame goes, in time order, to the
monitor and to every observer (a trace writer) before the caller sees the delivered frames.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Protocol

from canhil._core import tally
from canhil.bus.canfd import FdFrame
from canhil.bus.engine import BusEngine, ErrorFrame, FrameRecord
from canhil.bus.faults import FaultModel
from canhil.bus.frame import Frame
from canhil.bus.presets import BusPreset
from canhil.bus.restbus import Restbus
from canhil.bus.stats import BusMonitor
from canhil.bus.units import BitTime, BitTiming
from canhil.errors import InputError

if TYPE_CHECKING:
    import cantools.database

RUN_STEP_BITS = 10_000  # how far :meth:`BusSession.run` advances at a time (bounds the frames held)


class WireObserver(Protocol):
    """Sees the emulated wire: every delivered frame and every error frame at its end (seconds)."""

    def write(self, timestamp_s: float, frame: Frame) -> None: ...

    def write_error(self, timestamp_s: float) -> None: ...


def restbus_for_preset(db: cantools.database.Database, preset: BusPreset, timing: BitTiming, *,
                       messages_excluded: Iterable[str] = ()) -> Restbus | None:
    """The rest of the bus a preset plays from the DBC (None when it plays none): every periodic message
    except ``messages_excluded`` (the ones emulated elsewhere) and those of nodes the preset leaves out."""
    if not preset.restbus:
        return None
    unknown = sorted(set(preset.restbus_nodes) - {n.name for n in db.nodes})
    if unknown:
        raise InputError(f"bus preset {preset.name!r}: restbus_nodes {', '.join(unknown)} not in the DBC "
                         f"(its nodes: {', '.join(n.name for n in db.nodes)})")
    excluded_nodes = [n.name for n in db.nodes if preset.restbus_nodes and n.name not in preset.restbus_nodes]
    return Restbus.from_database(
        db, timing, senders_excluded=tuple(excluded_nodes), messages_excluded=tuple(messages_excluded),
        phasing=preset.phasing, seed=preset.seed, jitter_s=preset.jitter_us * 1e-6, payload=preset.payload,
        rate_scale=preset.load_scale)


class BusSession:
    """Engine + restbus + faults + monitor of one bus; observers see the wire.

    Time is in bit times (:attr:`timing` converts). :meth:`queue` frames, then :meth:`advance`: restbus
    releases up to then are queued, the engine runs, and the finished frames are counted by the monitor and
    shown to the observers (error frames in between, in time order); the delivered ones are returned.
    """

    def __init__(self, timing: BitTiming, *, restbus: Restbus | None = None, faults: FaultModel | None = None,
                 nodes: Iterable[str] = (), load_window_s: float | Fraction = 1.0) -> None:
        self.timing = timing
        self.restbus = restbus
        self._base_restbus: Restbus | None = None  # the restbus as built, once scale_restbus replaced it
        self._errors: deque[ErrorFrame] = deque()
        self.engine = BusEngine(timing, faults=faults, on_error=self._errors.append)
        self.monitor = BusMonitor(timing, load_window_s)
        self.observers: list[WireObserver] = []
        for node in (*nodes, *(restbus.nodes if restbus is not None else ())):
            self.add_node(node)

    @classmethod
    def from_preset(cls, preset: BusPreset, db: cantools.database.Database | None = None, *,
                    nodes: Iterable[str] = (), messages_excluded: Iterable[str] = (),
                    load_window_s: float | Fraction = 1.0) -> BusSession:
        """The bus a preset describes: its bit rate, its restbus from ``db`` and its bit-error rate."""
        timing = BitTiming(preset.bitrate, preset.data_bitrate)
        restbus = restbus_for_preset(db, preset, timing, messages_excluded=messages_excluded) \
            if db is not None else None
        faults = FaultModel(preset.bit_error_rate, seed=preset.seed) if preset.bit_error_rate > 0 else None
        return cls(timing, restbus=restbus, faults=faults, nodes=nodes, load_window_s=load_window_s)

    def add_observer(self, observer: WireObserver) -> None:
        self.observers.append(observer)

    def add_node(self, name: str) -> None:
        """A node on this bus (once; a second call for the same name does nothing)."""
        if name not in self.engine.nodes:
            self.engine.add_node(name)

    # -- traffic ----------------------------------------------------------------------------------------------
    def queue(self, node: str, frame: Frame | FdFrame, at: BitTime, tag: object = None, *,
              length: str = "exact") -> None:
        """Queue a frame at ``node`` at bit time ``at`` (``length``: see :meth:`BusEngine.queue`)."""
        self.engine.queue(node, frame, at, tag, length=length)

    def next_release(self) -> BitTime | None:
        """When the restbus next releases a frame (None: no restbus)."""
        return self.restbus.next_time() if self.restbus is not None else None

    def next_event_time(self) -> BitTime | None:
        """When the engine next finishes something, given what is queued now."""
        return self.engine.next_event_time()

    def advance(self, until: BitTime) -> list[FrameRecord]:
        """Run the bus up to ``until``; the frames delivered by then, in end order (lost ones only counted).

        (BusMonitor.frames written out: this runs at every end of frame.)"""
        restbus, engine = self.restbus, self.engine
        if restbus is not None:
            restbus.queue_due(engine, until)
        records = engine.advance(until)
        delivered = tally(self.monitor, records)
        if self.observers or self._errors:
            self._show(records, until)
        return delivered

    def _show(self, records: list[FrameRecord], until: BitTime) -> None:
        """Error frames to the monitor, and the wire to the observers, in time order: each error frame before
        the frame that ends at or after it."""
        for rec in records:
            if self._errors:
                self._flush_errors(rec.end)
            if not rec.lost and self.observers:
                t = self.timing.seconds(rec.end)
                for obs in self.observers:
                    obs.write(t, rec.frame)
        if self._errors:
            self._flush_errors(until)

    def run(self, until: BitTime) -> Iterator[FrameRecord]:
        """Advance to ``until`` in steps of :data:`RUN_STEP_BITS` (releases do not depend on the bus, so a
        step's releases can all be queued before it runs), yielding the delivered frames."""
        t: BitTime = 0
        while t < until:
            t = min(t + RUN_STEP_BITS, until)
            yield from self.advance(t)

    def _flush_errors(self, until: BitTime) -> None:
        """Error frames that ended by ``until``, in time order, before the frame that ends at ``until``."""
        errors = self._errors
        while errors and errors[0].end <= until:
            err = errors.popleft()
            self.monitor.error(err)
            t = self.timing.seconds(err.end)
            for obs in self.observers:
                obs.write_error(t)

    # -- results ----------------------------------------------------------------------------------------------
    def node_states(self) -> list[dict[str, Any]]:
        out = []
        for name in self.engine.nodes:
            s = self.engine.node_state(name)
            out.append({"name": name, "tec": s.tec, "rec": s.rec, "state": s.state})
        return out

    def summary(self, until: BitTime, *, windows: bool = True) -> dict[str, Any]:
        """The monitor's figures up to bit time ``until`` (see :meth:`BusMonitor.summary`)."""
        return self.monitor.summary(until, windows=windows)

    def scale_restbus(self, factor: float, at: BitTime) -> None:
        """From bit time ``at`` on, the restbus plays its messages at ``factor`` times the rates it was built
        with (1: as built); releases already queued stay queued. No restbus: nothing changes."""
        if self.restbus is None:
            return
        if self._base_restbus is None:
            self._base_restbus = self.restbus
        self.restbus = self._base_restbus.rescaled(factor, at)
