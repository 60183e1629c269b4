"""An attacker as a process of its own on a python-can bus (e.g. vcan0): it sniffs and sends whole frames.

The attack logic is :class:`canhil.secure.attacks.Attacker`; here it becomes an ECU (the :class:`~canhil.ecu.
protocol.Ecu` shape) whose port is its transport, run by :func:`canhil.ecu.realtime_runner.run_realtime` like the other
two. Its START/END count from the first command it sniffs that steers the car (CtrlStatus ACTIVE or SATURATED):
the moment the loop runs, so the attack lands at the same point of the scenario whatever each process's start-up
took. It ends at END (or on a signal); an attacker that sees no such command within its wait (a channel without
the loop) stops with an error instead of listening forever. The bus-off attack needs bits inside another node's
frame and exists only on the emulated bus.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

from canhil.bus.canfd import FdFrame
from canhil.bus.frame import Frame
from canhil.bus.units import BitTiming
from canhil.clock import NS_PER_S, Clock, ns
from canhil.codec.messages import Contract, CtrlStatus
from canhil.errors import SilentBusError
from canhil.secure.attacks import ATTACKER, CONTROLLER, Attacker, AttackSpec, Delivered

if TYPE_CHECKING:
    from cantools.database import Database


LISTEN_NS = 100_000_000  # a clock with nothing scheduled would return at once
DEFAULT_WAIT_S = 10.0  # for the loop to be seen: the controller steers within a few frames of the vehicle's start


class _Seen(NamedTuple):
    node: str
    frame: Frame


class AttackerEcu:
    """An :class:`Attacker` on a transport: every command frame received counts as the controller's.

    It is the attacker's port (``clock``, ``contract``, ``timing``, ``add_node``, ``inject``, ``observers``;
    ``bus`` is None: there is no emulated bus here) and an ECU to the runner.
    """

    bus = None  # frames go whole onto the transport

    def __init__(self, clock: Clock, contract: Contract, spec: AttackSpec, send: Callable[[Frame], None],
                 timing: BitTiming, wait_ns: int = int(DEFAULT_WAIT_S * NS_PER_S), channel: str = "the bus") -> None:
        self.clock = clock
        self.contract = contract
        self.timing = timing
        self._send = send
        self.observers: list[Callable[[Delivered], None]] = []
        self.attacker = Attacker(spec, self)
        self.origin_ns: int | None = None  # when the loop was first seen running
        self.wait_ns = wait_ns  # how long to listen for the loop before giving up
        self.channel = channel

    # -- the port -----------------------------------------------------------------------------------------
    def add_node(self, name: str) -> None:
        """On a real bus the attacker is a node by being connected."""

    def inject(self, node: str, frame: Frame | FdFrame, tag: object, *, length: str = "exact") -> None:
        self._send(frame)

    # -- the ECU ------------------------------------------------------------------------------------------
    @property
    def receives(self) -> list[tuple[int, bool]]:
        c = self.contract.command
        return [(c.frame_id, c.extended)]

    def start(self) -> None:
        """The attack is scheduled when the loop is first seen running; until then the clock only listens, for
        at most :attr:`wait_ns`."""
        self._listening = self.clock.every(LISTEN_NS, lambda: None)
        self._giving_up = self.clock.call_at(self.clock.now() + self.wait_ns, self._no_loop, priority=8)

    def _no_loop(self) -> None:
        c = self.contract.command
        raise SilentBusError(f"no {c.name} that steers the car (CtrlStatus ACTIVE or SATURATED) on {self.channel} "
                             f"within {self.wait_ns / NS_PER_S:g} s: the loop is not running there, nothing "
                             "to attack (--wait waits longer)")

    def on_frame(self, frame: Frame) -> None:
        if self.origin_ns is None:
            codec = self.contract.command
            status = CtrlStatus.of(codec.decode(frame.data[: codec.length], check=False)["CtrlStatus"])
            if status is None or not status.applied:
                return
            self.origin_ns = self.clock.now()
            self._listening.cancel()
            self._giving_up.cancel()
            self.attacker.start(self.origin_ns)
            self.clock.call_at(self.attacker.end_ns, self.clock.stop, priority=7)
        for observe in self.observers:
            observe(_Seen(CONTROLLER, frame))

    def finish(self) -> dict[str, Any]:
        origin = None if self.origin_ns is None else self.origin_ns / NS_PER_S
        return {**self.attacker.summary(), "loop_seen_at_s": origin}


@dataclass
class AttackerSpec:
    """One attack as an ECU process; ``bitrate`` is the bus's, which a flood's load refers to."""

    attack: AttackSpec
    bitrate: int = 500_000
    wait_s: float = DEFAULT_WAIT_S  # for the loop to be seen running, before giving up
    channel: str = "the bus"  # named in the error when the loop is never seen

    role: ClassVar[str] = "attacker"

    def until_ns(self, duration_s: float | None) -> int | None:
        """The run ends with the attack (its END after the loop was seen), unless told otherwise."""
        return None if duration_s is None else ns(duration_s)

    def lateness_bound_ns(self, contract: Contract) -> None:
        return None  # an attacker has no deadline of its own: it only reports how late it ran

    def check(self, db: Database, contract: Contract) -> None:
        """An attacker sends whatever it likes: nothing to check."""

    def open_trace(self) -> None:
        return None  # the vehicle ECU owns the emulated bus and writes the wire

    def build(self, clock: Clock, contract: Contract, db: Database, send: Callable[[Frame], None],
              trace: None) -> AttackerEcu:
        return AttackerEcu(clock, contract, self.attack, send, BitTiming(self.bitrate), ns(self.wait_s),
                           self.channel)


def attribute_commands(vehicle: dict[str, Any], controller: dict[str, Any] | None) -> dict[str, int] | None:
    """Commands the vehicle used, by real sender, from the payload counts of a run over a transport.

    A receiver on a real bus cannot tell who sent a frame, so the vehicle counts the payloads it used and the
    controller those it sent; a payload used more often than the controller sent it was the attacker's. Exact
    for forged frames; for replayed ones a lower bound (a replay used in place of a lost original looks
    genuine). Takes the counts out of both summaries; None without the controller's.
    """
    used = vehicle.pop("used_payloads", None)
    sent = controller.pop("sent_payloads", None) if controller is not None else None
    if used is None or sent is None:
        return None
    forged = sum(max(0, n - sent.get(data, 0)) for data, n in used.items())
    return {CONTROLLER: sum(used.values()) - forged, ATTACKER: forged}
