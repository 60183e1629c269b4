"""What the emulation reads from a DBC, copied out of cantools' objects into plain ones, and cached on disk.

``canhil sim`` needs a DBC's messages, their signals' layout and a few attributes. Reading them from a cached
cantools ``Database`` means importing cantools to unpickle it, and cantools imports python-can: about 0.1 s,
half of a short run's start-up. :func:`load_network` gives the same facts as a :class:`Network`, whose
classes mirror the attribute names of cantools' ``Database``, ``Message``, ``Signal`` and ``Node`` (so the
code that reads a database reads a network unchanged), from an on-disk cache that needs no cantools; only a
cache miss parses the DBC with cantools. A network cannot decode with cantools' generic path, so a DBC with
a message that needs it (float or multiplexed signals) is returned as the cantools ``Database`` itself.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from canhil.cache import cached
from canhil.codec.dbc import database_format, default_dbc_path, load_database, read_database_text
from canhil.codec.messages import Contract
from canhil.codec.roles import RoleMap, load_map

if TYPE_CHECKING:
    import cantools.database

FORMAT = 2  # bump when the classes below change shape

# Named tuples (see canhil.record for the choice): a cheap start is what this module is for.


class Attribute(NamedTuple):
    value: Any


class AttributeDefinition(NamedTuple):
    default_value: Any


class DbcSpecifics(NamedTuple):
    """cantools' ``DbcSpecifics``: the DBC attributes of a message or of the database."""

    attributes: Mapping[str, Attribute]
    attribute_definitions: Mapping[str, AttributeDefinition]

    @classmethod
    def of(cls, dbc: Any) -> DbcSpecifics | None:
        if dbc is None:
            return None
        return cls({k: Attribute(a.value) for k, a in dbc.attributes.items()},
                   {k: AttributeDefinition(d.default_value) for k, d in dbc.attribute_definitions.items()})


class Signal(NamedTuple):
    name: str
    start: int
    length: int
    byte_order: str
    is_signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str | None
    choices: Mapping[int, str] | None  # cantools' labels, as strings
    multiplexer_ids: tuple[int, ...] | None
    is_multiplexer: bool

    @classmethod
    def of(cls, s: Any) -> Signal:
        choices = {int(k): str(v) for k, v in s.choices.items()} if s.choices is not None else None
        ids = tuple(s.multiplexer_ids) if s.multiplexer_ids is not None else None
        return cls(s.name, s.start, s.length, s.byte_order, bool(s.is_signed), bool(s.is_float), s.scale,
                   s.offset, s.minimum, s.maximum, s.unit, choices, ids, bool(s.is_multiplexer))


class Message(NamedTuple):
    name: str
    frame_id: int
    is_extended_frame: bool
    is_fd: bool
    length: int
    cycle_time: int | None
    senders: tuple[str, ...]
    signals: tuple[Signal, ...]
    dbc: DbcSpecifics | None

    @classmethod
    def of(cls, m: Any) -> Message:
        return cls(m.name, m.frame_id, bool(m.is_extended_frame), bool(getattr(m, "is_fd", False)), m.length,
                   m.cycle_time, tuple(m.senders or ()), tuple(Signal.of(s) for s in m.signals),
                   DbcSpecifics.of(m.dbc))

    def get_signal_by_name(self, name: str) -> Signal:
        return _by_name(self.signals, name)


class Node(NamedTuple):
    name: str


class Network(NamedTuple):
    """The messages, nodes and DBC attributes of a database, as :func:`load_network` returns them."""

    messages: tuple[Message, ...]
    nodes: tuple[Node, ...]
    dbc: DbcSpecifics | None

    @classmethod
    def of(cls, db: cantools.database.Database) -> Network:
        return cls(tuple(Message.of(m) for m in db.messages), tuple(Node(n.name) for n in db.nodes),
                   DbcSpecifics.of(db.dbc))

    def get_message_by_name(self, name: str) -> Message:
        return _by_name(self.messages, name)


def _by_name(items: tuple[Any, ...], name: str) -> Any:
    """The item called ``name``; KeyError as cantools raises."""
    for item in items:
        if item.name == name:
            return item
    raise KeyError(name)


def needs_cantools(db: cantools.database.Database) -> bool:
    """A message that only cantools' generic path decodes (see :class:`canhil.codec.messages.MessageCodec`)."""
    return any(s.is_float or s.multiplexer_ids or s.is_multiplexer for m in db.messages for s in m.signals)


def load_network(path: str | os.PathLike[str] | None = None, *,
                 strict: bool = True) -> Network | cantools.database.Database:
    """The network of a DBC (or ARXML, KCD, SYM) file, with :func:`canhil.codec.dbc.load_database`'s checks
    and errors; the cantools ``Database`` when one of its messages needs cantools to decode."""
    path = Path(path) if path is not None else default_dbc_path()
    fmt = database_format(path)
    raw = read_database_text(path, fmt)
    digest = hashlib.sha256(raw.encode("utf-8", "surrogatepass")).hexdigest()

    def build() -> Network | None:
        db = load_database(path, strict=strict)
        return None if needs_cantools(db) else Network.of(db)

    network = cached("network", (FORMAT, digest, fmt, strict, _cantools_build()), build)
    return network if network is not None else load_database(path, strict=strict)


def _cantools_build() -> tuple[str, int]:
    """Which cantools parsed the cached entry, without importing it: its package file and when that was
    installed (another version of cantools may parse the same file otherwise)."""
    spec = importlib.util.find_spec("cantools")
    origin = spec.origin if spec is not None and spec.origin else ""
    try:
        return origin, os.stat(origin).st_mtime_ns
    except OSError:
        return origin, 0


# What a run reads of its network: the DBC (with the map's periods; a Network, or the cantools Database when a
# message needs cantools to decode) and the contract of the map on it. (The functional form: see SensorFrame in
# canhil.ecu.vehicle_ecu.)
class Loop(NamedTuple):
    db: Any
    contract: Contract


def open_network(network: RoleMap | str | os.PathLike[str] | None = None, dbc: str | os.PathLike[str] | None = None,
                 *, cantools: bool = False, strict: bool = True) -> Loop:
    """The network of a run: a map (a file, a loaded one, or None: the packaged ``canhil.toml``) on its DBC, or on
    ``dbc`` when given (``--dbc``). ``cantools``: the DBC as a cantools ``Database`` (see :func:`load_network`).

    The map's periods become the messages' cycle times (``GenMsgCycleTime``): the control messages' ``period_ms``,
    and the restbus's ``period_ms`` and ``default_period_ms`` for messages without one; so the restbus, the
    response-time analysis and the review see the periods the run uses."""
    roles = network if isinstance(network, RoleMap) else load_map(network)
    roles = roles.with_dbc(dbc)
    db = load_database(roles.dbc, strict=strict) if cantools else load_network(roles.dbc, strict=strict)
    db = with_periods(db, roles)
    return Loop(db, Contract.from_map(db, roles))


def with_periods(db: Any, roles: RoleMap) -> Any:
    """``db`` with the map's periods as cycle times (a copy; ``db`` itself when the map sets none)."""
    periods = {s.message: s.period_ms for s in roles.sections if s.period_ms is not None}
    control = {s.message: s.name for s in roles.sections}
    names = {m.name for m in db.messages}
    for name, period in roles.restbus_periods:
        key = f"restbus.period_ms.{name}"
        if name not in names:
            raise roles.error(key, f"lacks message '{name}'", dbc=True)
        if name in control:
            raise roles.error(key, f"'{name}' is the {control[name]} message: give its period as "
                                   f"{control[name]}.period_ms")
        periods[name] = period
    if roles.default_period_ms is not None:
        for m in db.messages:
            if not m.cycle_time and m.name not in periods and m.name not in control:
                periods[m.name] = roles.default_period_ms
    if not periods:
        return db
    if isinstance(db, Network):
        return db._replace(messages=tuple(m._replace(cycle_time=periods[m.name]) if m.name in periods else m
                                          for m in db.messages))
    import copy  # a cantools Database (float or multiplexed signals): only such a run pays for the copy

    db = copy.deepcopy(db)
    for m in db.messages:
        if m.name in periods:
            m.cycle_time = periods[m.name]
    return db
