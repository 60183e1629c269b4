"""An attacker as a process of its own on a python-can bus (e.g. vcan0): it sniffs and sends whole frames.

The attack logic is :class:`canhil.secure.attacks.Attacker`; here it becomes an ECU (the :class:`~canhil.ecu.
protocol.Ecu` shape) whose port is its transport, run by :func:`canhil.ecu.runner.run_realtime` like the other
two. Its START/END count from the process's own start. The bus-off attack needs bits inside another node's
frame and exists only on the emulated bus.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

from canhil.bus.canfd import FdFrame
from canhil.bus.frame import Frame
from canhil.bus.units import BitTiming
from canhil.clock import Clock, ns
from canhil.codec.messages import Contract
from canhil.secure.attacks import CONTROLLER, Attacker, AttackSpec, Delivered

if TYPE_CHECKING:
    from cantools.database import Database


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
                 timing: BitTiming) -> None:
        self.clock = clock
        self.contract = contract
        self.timing = timing
        self._send = send
        self.observers: list[Callable[[Delivered], None]] = []
        self.attacker = Attacker(spec, self)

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
        self.attacker.start()

    def on_frame(self, frame: Frame) -> None:
        for observe in self.observers:
            observe(_Seen(CONTROLLER, frame))

    def finish(self) -> dict[str, Any]:
        return self.attacker.summary()


@dataclass
class AttackerSpec:
    """One attack as an ECU process; ``bitrate`` is the bus's, which a flood's load refers to."""

    attack: AttackSpec
    bitrate: int = 500_000

    role: ClassVar[str] = "attacker"

    def until_ns(self, duration_s: float | None) -> int:
        """The run ends with the attack unless told otherwise."""
        return self.attack.end_ns if duration_s is None else ns(duration_s)

    def lateness_bound_ns(self, contract: Contract) -> None:
        return None  # an attacker has no deadline of its own: it only reports how late it ran

    def open_trace(self) -> None:
        return None  # the vehicle ECU owns the emulated bus and writes the wire

    def build(self, clock: Clock, contract: Contract, db: Database, send: Callable[[Frame], None],
              trace: None) -> AttackerEcu:
        return AttackerEcu(clock, contract, self.attack, send, BitTiming(self.bitrate))
