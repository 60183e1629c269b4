"""Attacker nodes on the emulated bus: injection, replay, flooding and the bus-off attack.

An attack is ``KIND:START-END[:key=value,...]`` (seconds of emulated time), e.g. ``injection:2-3:steer=0.02``:

=========  ==============================================================================================
kind       what the attacker node does between START and END
=========  ==============================================================================================
injection  forges the command: right after each command it sniffs (or at ``rate`` frames/s) it sends one
           with ``steer`` (rad) and ``fyf`` (N), status ACTIVE, a valid E2E CRC and the sniffed alive
           counter + 1; on a SecOC bus in the secured frame's shape, with the sniffed freshness + 1 and a
           guessed (seeded random) MAC, since it has no key
replay     re-sends command frames it recorded earlier in the run, one right after each command it sniffs
           (or at ``rate`` frames/s), each time the oldest recorded one whose alive counter continues the
           sequence, so E2E takes it for the next frame
flood      sends frames of ID 0x000 (the highest priority) at ``load`` of the bus (1 = back to back), each
           as long as the worst-case stuffing makes an 8-byte frame (135 bits): the most bus time per frame
busoff     destroys the controller's command frames with aimed error frames (its own frames collide) until
           the controller's transmit error counter drives it bus-off; again after each recovery
=========  ==============================================================================================

``seed`` makes the guessed MACs and the flood payload reproducible. An attacker works on a *port*: the vehicle
ECU's emulated bus (the only place frames meet in one process) or a python-can transport of its own (a real
process on vcan0). A port gives ``clock``, ``contract``, ``timing`` (the bus's bit timing), ``add_node(name)``,
``inject(node, frame, tag, length=)``, ``observers`` (told of every delivered frame, as a record with ``node`` and
``frame``) and ``bus`` (the emulated bus session, for the aimed errors of the bus-off attack; None on a
transport).
"""

from __future__ import annotations

import random
from collections import deque
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Protocol

from canhil.bus.canfd import FdFrame
from canhil.bus.faults import FaultModel
from canhil.bus.frame import Frame, worst_bits
from canhil.bus.rta import MessageSpec
from canhil.codec.e2e import COUNTER_BYTE, COUNTER_MODULO
from canhil.codec.messages import CtrlStatus
from canhil.errors import InputError, NotBuiltError
from canhil.record import Frozen

if TYPE_CHECKING:
    from collections.abc import Callable

    from canhil.bus.session import BusSession
    from canhil.bus.units import BitTiming
    from canhil.clock import Clock, Event
    from canhil.codec.messages import Contract

KINDS = ("injection", "replay", "flood", "busoff")
_OPTIONS = {"steer": float, "fyf": float, "rate": float, "load": float, "seed": int}  # KIND:T0-T1:key=value
ATTACKER = "ATK"
CONTROLLER = "LCC"
FLOOD_ID = 0x000
BUS_OFF_HITS = 32  # 32 errors × 8 = TEC 256: bus-off
_RECORD_DEPTH = 2000
_POLL_NS = 1_000_000
NS_PER_S = 1_000_000_000
BUS_OFF_NOT_BUILT = (
    "the bus-off attack is not built for an attacker process: its hits are bit errors inside the controller's "
    "frames while they are on the wire, re-aimed by the controller's error counter, and over a transport (vcan0, "
    "virtual) the attacker sees a frame only after its end and never that counter; use the emulated bus "
    "(canhil sim --attack busoff:..., canhil attack report)")


class AttackSpec(Frozen):
    """One attacker node: its kind, when it attacks and the settings of its kind (``--attack KIND:T0-T1:k=v``)."""

    __slots__ = _fields = ("kind", "start_s", "end_s", "steer", "fyf", "rate", "load", "seed")
    kind: str
    start_s: float
    end_s: float
    steer: float  # injection: forged front road-wheel angle command (rad)
    fyf: float  # injection: forged FyfDemand (N)
    rate: float  # injection/replay: frames/s; 0: one right after each sniffed command
    load: float  # flood: share of the bus
    seed: int

    def __init__(self, kind: str, start_s: float, end_s: float, steer: float = 0.02, fyf: float = 3000.0,
                 rate: float = 0.0, load: float = 1.0, seed: int = 0) -> None:
        self._assign(locals())
        where = f"attack {kind}:{start_s:g}-{end_s:g}"
        if kind not in KINDS:
            raise InputError(f"attack kind {kind!r} unknown (known: {', '.join(KINDS)})")
        if not 0 <= start_s < end_s:
            raise InputError(f"{where}: needs 0 <= START < END")
        if rate < 0 or not 0 < load <= 1:
            raise InputError(f"{where}: rate must be >= 0 and load within (0, 1]")

    @classmethod
    def parse(cls, text: str) -> AttackSpec:
        parts = text.split(":")
        if len(parts) not in (2, 3) or "-" not in parts[1]:
            raise InputError(f"attack {text!r}: expected KIND:START-END[:key=value,...], e.g. injection:2-3:steer=0.02")
        start, _, end = parts[1].partition("-")
        values: dict[str, Any] = {}
        for item in parts[2].split(",") if len(parts) == 3 and parts[2] else []:
            key, eq, value = item.partition("=")
            if not eq or key not in _OPTIONS:
                raise InputError(f"attack {text!r}: unknown option {key!r} (known: {', '.join(_OPTIONS)})")
            values[key] = value
        try:
            return cls(parts[0], float(start), float(end), **{k: _OPTIONS[k](v) for k, v in values.items()})
        except ValueError as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"attack {text!r}: not a number ({exc})") from None

    @property
    def start_ns(self) -> int:
        return round(self.start_s * NS_PER_S)

    @property
    def end_ns(self) -> int:
        return round(self.end_s * NS_PER_S)

    def label(self) -> str:
        return f"{self.kind}:{self.start_s:g}-{self.end_s:g}"


def flood_frame(seed: int = 0) -> Frame:
    """The flooding frame: ID 0x000, 8 data bytes (charged the worst-case length on the bus)."""
    return Frame(FLOOD_ID, random.Random(seed).randbytes(8))


def flood_spec(spec: AttackSpec, bitrate: int) -> MessageSpec:
    """The flood as a periodic message, for the response-time analysis of the attacked bus."""
    return MessageSpec("flood", FLOOD_ID, False, 8, flood_period_bits(spec) / Fraction(bitrate))


def flood_period_bits(spec: AttackSpec) -> Fraction:
    return Fraction(worst_bits(flood_frame(spec.seed))) / Fraction(str(spec.load))


class Delivered(Protocol):
    """A frame the port saw delivered, and the node that sent it."""

    node: str
    frame: Frame | FdFrame


class AttackPort(Protocol):
    """Where an attacker works: the vehicle ECU's emulated bus, or a transport of its own (see the module)."""

    clock: Clock
    contract: Contract
    timing: BitTiming
    bus: BusSession | None
    observers: list[Callable[[Delivered], None]]

    def add_node(self, name: str) -> None: ...

    def inject(self, node: str, frame: Frame | FdFrame, tag: object, *, length: str = "exact") -> None: ...


class Attacker:
    """One attack on a vehicle ECU's emulated bus; :meth:`start` before the clock runs."""

    def __init__(self, spec: AttackSpec, vehicle: AttackPort) -> None:
        if spec.kind == "busoff" and vehicle.bus is None:
            raise NotBuiltError(BUS_OFF_NOT_BUILT)
        self.spec = spec
        self.start_ns, self.end_ns = spec.start_ns, spec.end_ns
        self.vehicle = vehicle
        self.clock = vehicle.clock
        self.command = vehicle.contract.command
        self._ready = CtrlStatus.ACTIVE.value
        self.rng = random.Random(spec.seed)
        self.sent = 0
        self._last: Frame | FdFrame | None = None  # the last genuine command frame seen
        self._recorded: deque[Frame | FdFrame] = deque(maxlen=_RECORD_DEPTH)
        self._task: Event | None = None

    # -- schedule -----------------------------------------------------------------------------------------
    def start(self, origin_ns: int = 0) -> None:
        """Schedule the attack; START and END count from the clock time ``origin_ns``."""
        self.start_ns, self.end_ns = origin_ns + self.spec.start_ns, origin_ns + self.spec.end_ns
        self.vehicle.add_node(ATTACKER)
        self.vehicle.observers.append(self._observe)
        self.clock.call_at(self.start_ns, self._begin, priority=6)
        self.clock.call_at(self.end_ns, self._end, priority=6)

    def active(self, now: int | None = None) -> bool:
        now = self.clock.now() if now is None else now
        return self.start_ns <= now < self.end_ns

    def _begin(self) -> None:
        kind, spec = self.spec.kind, self.spec
        if kind == "flood":
            period = flood_period_bits(spec)
            period_ns = max(1, round(period * NS_PER_S / self.vehicle.timing.bitrate))
            if spec.load >= 1:
                self._send(flood_frame(spec.seed), "flood", "worst")  # one always pending: the bus is never free
            self._task = self.clock.every(period_ns, self._flood, offset=self.clock.now(), priority=6)
        elif kind == "busoff":
            engine = self.vehicle.bus.engine
            if engine.faults is None:
                engine.faults = FaultModel(seed=spec.seed)
            self._task = self.clock.every(_POLL_NS, self._aim, offset=self.clock.now(), priority=6)
        elif spec.rate > 0:
            period_ns = max(1, round(NS_PER_S / spec.rate))
            self._task = self.clock.every(period_ns, self._forge_now, offset=self.clock.now(), priority=6)

    def stop(self) -> None:
        """End the attack now (before its END): its label then gives the span it really ran."""
        now = self.clock.now()
        if now >= self.end_ns:
            return
        self.end_ns = now
        self.spec = self.spec.replace(end_s=max(now / NS_PER_S, self.spec.start_s + 1e-9))
        self._end()

    def _end(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self.spec.kind == "busoff":
            cmd = self.command
            self.vehicle.bus.engine.faults.disarm(cmd.frame_id, extended=cmd.extended, node=CONTROLLER)

    # -- what it sees -------------------------------------------------------------------------------------
    def _observe(self, rec: Delivered) -> None:
        frame = rec.frame
        if rec.node != CONTROLLER or frame.can_id != self.command.frame_id:
            return
        self._last = frame
        if not self.active():
            self._recorded.append(frame)
        elif self.spec.kind in ("injection", "replay") and self.spec.rate == 0:
            # right after the genuine frame; not from inside the bus's own bookkeeping
            self.clock.call_at(self.clock.now(), self._forge_now, priority=6)

    # -- what it sends ------------------------------------------------------------------------------------
    def _send(self, frame: Frame | FdFrame, tag: str, length: str = "exact") -> None:
        self.vehicle.inject(ATTACKER, frame, f"{ATTACKER}:{tag}", length=length)
        self.sent += 1

    def _flood(self) -> None:
        if self.active():
            self._send(flood_frame(self.spec.seed), "flood", "worst")

    def _aim(self) -> None:
        engine, cmd = self.vehicle.bus.engine, self.command
        if not self.active() or engine.node_state(CONTROLLER).state == "bus-off":
            return
        if engine.faults.aimed(cmd.frame_id, extended=cmd.extended, node=CONTROLLER) == 0:
            engine.faults.aim(cmd.frame_id, extended=cmd.extended, count=BUS_OFF_HITS, node=CONTROLLER)

    def _forge_now(self) -> None:
        if not self.active() or self._last is None:
            return
        frame = self._forged() if self.spec.kind == "injection" else self._replayed()
        if frame is not None:
            self._send(frame, self.spec.kind)

    def _next_counter(self) -> int:
        return ((self._last.data[COUNTER_BYTE] & 0x0F) + 1) % COUNTER_MODULO

    def _forged(self) -> Frame | FdFrame:
        codec, last = self.command, self._last
        values = codec.decode(last.data[: codec.length], check=False)
        values.update({"SteerAngleCmd": self.spec.steer, "FyfDemand": self.spec.fyf, "CtrlStatus": self._ready})
        pdu = codec.encode(values, counter=self._next_counter(), clamp=True)
        if type(last) is not FdFrame:
            return Frame(codec.frame_id, pdu, extended=codec.extended)
        # the secured shape: PDU ‖ freshness low byte + 1 ‖ a guessed MAC
        trailer = len(last.data) - codec.length
        fv = bytes([(last.data[codec.length] + 1) & 0xFF])
        return last.with_data(pdu + fv + self.rng.randbytes(trailer - 1))

    def _replayed(self) -> Frame | FdFrame | None:
        if not self._recorded:
            return None
        want = self._next_counter()
        for i, frame in enumerate(self._recorded):
            if frame.data[COUNTER_BYTE] & 0x0F == want:
                del self._recorded[i]
                return frame
        return self._recorded.popleft()

    def summary(self) -> dict[str, Any]:
        return {"attack": self.spec.label(), "frames_sent": self.sent}
