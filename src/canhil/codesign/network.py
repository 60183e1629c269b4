"""The bus and task periods a design is for, and its worst-case loop delay.

Two numbers come out of the response-time analysis (:func:`canhil.ecu.budget.loop_delay_budget`):

* ``bound_s`` — the worst case of what the vehicle ECU measures as the loop delay: from the sampling instant to
  the end of the command frame that echoes it (sensor WCRT + sampling/task phase + command WCRT + bit rounding);
* ``with_hold_s`` — ``bound_s`` plus the longest time a command stays in effect (the hold: one command period
  plus the command's response-time spread). The plant is driven, at worst, by a command computed from data
  this old; it is the bound of the time-varying input delay of the sampled loop (Fridman's input-delay
  reading of a zero-order hold), and the delay a design must tolerate.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canhil.bus.presets import BusPreset
from canhil.bus.rta import MessageSpec
from canhil.codec.messages import Contract
from canhil.codec.network import open_network
from canhil.codec.roles import RoleMap
from canhil.ecu.budget import DelayBudget, loop_delay_budget, loop_message_specs
from canhil.errors import FileAccessError, InputError

if TYPE_CHECKING:
    from cantools.database import Database


@dataclass(frozen=True)
class Network:
    """A bus (DBC + preset) with the ECUs' task periods (None: the DBC's GenMsgCycleTime); the contract's
    ``roles`` are the network map it was loaded with."""

    db: Database = dataclasses.field(repr=False)
    contract: Contract = dataclasses.field(repr=False)
    dbc_path: Path
    preset: BusPreset
    sensor_period_s: float | None = None
    controller_period_s: float | None = None
    event_triggered: bool = False

    @staticmethod
    def load(dbc_path: str | Path | None, preset: BusPreset, *, roles: RoleMap | Path | None = None,
             **periods: Any) -> Network:
        """The network map ``roles`` (None: the packaged one) on ``dbc_path`` (None: the map's DBC)."""
        db, contract = open_network(roles, dbc_path, cantools=True)
        return Network(db, contract, contract.roles.dbc, preset, **periods)

    def replace(self, **changes: Any) -> Network:
        return dataclasses.replace(self, **changes)

    def specs(self) -> list[MessageSpec]:
        """The periodic messages on this bus as the analysis sees them."""
        return loop_message_specs(self.db, self.contract, self.preset, sensor_period_s=self.sensor_period_s,
                                  controller_period_s=self.controller_period_s,
                                  event_triggered=self.event_triggered)

    def with_ids(self, ids: dict[str, int]) -> Network:
        """This network with some messages' identifiers changed (in a copy of the database)."""
        db = copy.deepcopy(self.db)
        for name, frame_id in ids.items():
            try:
                db.get_message_by_name(name).frame_id = frame_id
            except KeyError:
                raise InputError(f"the DBC has no message {name!r}") from None
        db.refresh()
        taken: dict[tuple[int, bool], str] = {}
        for m in db.messages:
            other = taken.setdefault((m.frame_id, bool(m.is_extended_frame)), m.name)
            if other != m.name:
                raise InputError(f"identifier 0x{m.frame_id:X} is used by both {other!r} and {m.name!r}")
        return dataclasses.replace(self, db=db, contract=Contract.from_map(db, self.contract.roles))

    def write_dbc(self, path: Path) -> Network:
        """Write this network's database (e.g. with changed identifiers) so that runs can load it."""
        import cantools

        try:
            cantools.database.dump_file(self.db, str(path))
        except OSError as exc:
            raise FileAccessError(f"cannot write {path}: {exc.strerror or exc}") from None
        return dataclasses.replace(self, dbc_path=path)

    def describe(self) -> str:
        mode = "event-triggered" if self.event_triggered else "periodic"
        return f"{self.preset.name} at {self.preset.bitrate // 1000} kbit/s, {mode} controller"


@dataclass(frozen=True)
class LoopDelay:
    """The analytical worst cases of one network (seconds; inf when the bus is overloaded)."""

    budget: DelayBudget
    bound_s: float
    with_hold_s: float

    @property
    def bounded(self) -> bool:
        return self.budget.bounded

    def to_dict(self) -> dict[str, Any]:
        bounded = self.bounded
        return {"bound_s": self.bound_s if bounded else None,
                "with_hold_s": self.with_hold_s if bounded else None, "budget": self.budget.to_dict()}


def loop_delay(net: Network) -> LoopDelay:
    b = loop_delay_budget(net.db, net.contract, net.preset, sensor_period_s=net.sensor_period_s,
                          controller_period_s=net.controller_period_s, event_triggered=net.event_triggered)
    return LoopDelay(b, b.total_s, b.total_s + b.hold_s)


def loop_period(budget: DelayBudget) -> float:
    """The period the controller samples and commands at: its task's, or the sensor's when event-triggered."""
    return budget.sensor_period_s if budget.event_triggered else budget.controller_period_s
