"""An attacker as a process of its own on a python-can bus (e.g. vcan0): it sniffs and sends whole frames.

The attack logic is :class:`canhil.secure.attacks.Attacker`; here it gets a port made of a real-time clock and a
transport. Its START/END count from the process's own start. The bus-off attack needs bits inside another
node's frame and exists only on the emulated bus.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from canhil.bus.units import BitTiming
from canhil.clock import NS_PER_S, RealTimeClock
from canhil.codec.messages import Contract
from canhil.ecu.runner import stop_on_signals
from canhil.ecu.transport import Transport, open_bus
from canhil.secure.attacks import CONTROLLER, Attacker, AttackSpec


class _Seen(NamedTuple):
    node: str
    frame: Any


class TransportPort:
    """What an :class:`Attacker` needs, on a transport: every command frame received counts as the controller's."""

    bus = None  # no emulated bus: frames go whole onto the transport

    def __init__(self, clock: RealTimeClock, contract: Contract, transport: Transport, timing: BitTiming) -> None:
        self.clock = clock
        self.contract = contract
        self.timing = timing
        self.transport = transport
        self.observers: list[Callable[[Any], None]] = []

    def add_node(self, name: str) -> None:
        """On a real bus the attacker is a node by being connected."""

    def inject(self, node: str, frame: Any, tag: object, *, length: str = "exact") -> None:
        self.transport.send(frame)

    def on_frame(self, frame: Any) -> None:
        for observe in self.observers:
            observe(_Seen(CONTROLLER, frame))


def run_attacker(spec: AttackSpec, interface: str, channel: str, *, bitrate: int = 500_000,
                 time_scale: float = 1.0, dbc: str | Path | None = None,
                 on_ready: Callable[[], None] | None = None, busy_wait: bool = False) -> dict[str, Any]:
    """Run one attack until its end (or a signal); the summary says what it sent."""
    from canhil.codec.dbc import default_dbc_path, load_database

    path = dbc if dbc is not None else default_dbc_path()
    contract = Contract.from_database(load_database(path), path=path)
    clock = RealTimeClock(time_scale, busy=busy_wait)
    bus = open_bus(interface, channel)
    try:
        with stop_on_signals(clock):
            port: TransportPort
            transport = Transport(bus, lambda f: port.on_frame(f), lambda: clock.now() / NS_PER_S)
            port = TransportPort(clock, contract, transport, BitTiming(bitrate))
            transport.accept_only([(contract.command.frame_id, contract.command.extended)])
            clock.add_poller(transport.poll)
            attacker = Attacker(spec, port)
            attacker.start()
            if on_ready is not None:
                on_ready()
            clock.run(until=spec.end_ns)
    finally:
        bus.shutdown()
    return {**attacker.summary(), "mode": "real-time", "role": "attacker", "time_scale": time_scale,
            "duration_s": clock.now() / NS_PER_S, "interface": interface, "channel": channel}
