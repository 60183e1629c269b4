"""What every ECU looks like to the runner that puts it on a clock and a transport, and what it is built from."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

from canhil.bus.frame import Frame
from canhil.bus.tracelog import WireWriter
from canhil.clock import Clock
from canhil.codec.messages import Contract

if TYPE_CHECKING:
    from cantools.database import Database


class Ecu(Protocol):
    """An ECU: scheduled on its clock by ``start``, fed the frames it listens to, summarised by ``finish``."""

    @property
    def receives(self) -> list[tuple[int, bool]]:
        """The (frame id, extended) pairs it listens to on its transport."""
        ...

    def start(self) -> None:
        """Put its tasks on its clock."""
        ...

    def on_frame(self, frame: Frame) -> None:
        """A frame it listens to arrived from the transport."""
        ...

    def finish(self) -> dict[str, Any]:
        """Bring its state up to the clock's now and return the summary of its run."""
        ...


@runtime_checkable
class StampedEcu(Protocol):
    """An ECU that reads each received frame's receive timestamp (the vehicle ECU on the wire): the real-time
    runner sets ``receive_timestamp`` to a function that says python-can's ``Message.timestamp`` (seconds since
    the epoch) of the frame being handed to ``on_frame``."""

    receive_timestamp: Callable[[], float] | None


class EcuSpec(Protocol):
    """Everything one ECU process needs, as plain values: the real-time runner asks it the rest."""

    role: ClassVar[str]  # the summary's "role"

    def until_ns(self, duration_s: float | None) -> int | None:
        """When its run ends (None: when stopped), unless ``duration_s`` says otherwise."""
        ...

    def lateness_bound_ns(self, contract: Contract) -> int | None:
        """How late an event may run before the run stops (None: no bound), unless told otherwise."""
        ...

    def check(self, db: Database, contract: Contract) -> None:
        """Refuse, before anything starts, a network that cannot carry what this ECU sends or needs."""
        ...

    def open_trace(self) -> WireWriter | None:
        """The writer of the wire it owns, if it owns one and was asked for a trace."""
        ...

    def build(self, clock: Clock, contract: Contract, db: Database, send: Callable[[Frame], None],
              trace: WireWriter | None) -> Ecu:
        """The ECU on this clock, sending with ``send``."""
        ...
