"""The role map: which message and signal of a DBC plays each part of the loop, and in which unit.

The ECUs speak in roles (the yaw rate, the speed, the steering command ...) and in SI units. A network map, a
small TOML file, says where each role is in the user's DBC::

    dbc = "car.dbc"              # relative to the map file

    [sensors]                    # sent by the vehicle ECU, received by the controller
    message = "ESP_21"
    e2e = "none"                 # "P01" (AUTOSAR E2E Profile 1) or "none"
    yaw_rate = "YawRate"         # the signal's unit comes from the DBC (deg/s here) ...
    speed = { signal = "VehSpd", unit = "km/h" }   # ... or from the map, when the DBC has none

    [command]                    # sent by the controller (the device under test)
    message = "LKA_Cmd"
    steer_angle = "SteerAngleReq"

:func:`load_map` reads and checks a map on its own (keys, types, values); :meth:`canhil.codec.Contract.from_map`
checks it against the DBC and builds the codecs that present the roles under canhil's own signal names
(:data:`ROLES`) in SI units. The packaged ``canhil.toml`` (next to ``canhil.dbc``) is the map of the packaged
network and the default of every command.

Errors name the map file, the key and its line (tomllib reports no positions of keys, so :func:`key_lines`
finds them in the text).
"""

# No ``from __future__ import annotations`` here: a NamedTuple's string annotations are each compiled into a
# ForwardRef when its class is made, a few milliseconds of every start for these four; real ones cost nothing.
import functools
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from canhil.cache import cached, source_digest
from canhil.errors import ParseError
from canhil.files import parse_toml, read_text

SECTIONS = ("sensors", "chassis", "command")
REQUIRED_SECTIONS = ("sensors", "command")
E2E_PROFILES = ("P01", "none")
DEFAULT_CRC, DEFAULT_COUNTER = "Crc", "AliveCounter"  # canhil's names of the E2E Profile 1 signals
MAX_PERIOD_MS = 65_535  # the largest GenMsgCycleTime a DBC can state


class Role(NamedTuple):
    """One part of the loop: where it goes in the map, the signal name the ECUs use for it, its quantity."""

    section: str
    key: str
    signal: str  # canhil's name (that of the packaged DBC), which the ECUs and the codecs use
    quantity: str  # a key of UNITS
    what: str  # for messages and the docs


ROLES: tuple[Role, ...] = (
    Role("sensors", "yaw_rate", "YawRate", "angular_rate", "measured yaw rate r"),
    Role("sensors", "speed", "VehSpeed", "speed", "longitudinal speed vx"),
    Role("sensors", "steer_request", "SteerWheelReq", "angle", "driver's front road-wheel steering request"),
    Role("sensors", "lat_accel", "LatAccel", "acceleration", "measured lateral acceleration"),
    Role("sensors", "sample_time", "SampleTime", "time", "sampling instant, whole ms modulo its wrap"),
    Role("chassis", "front_force", "FyfActual", "force", "actual front axle lateral force"),
    Role("chassis", "lat_velocity", "LatVelocity", "speed", "lateral velocity vy (the LQR laws need it)"),
    Role("chassis", "steer_angle", "SteerAngleActual", "angle", "actual front road-wheel angle"),
    Role("command", "steer_angle", "SteerAngleCmd", "angle", "commanded front road-wheel angle"),
    Role("command", "front_force", "FyfDemand", "force", "demanded front axle lateral force"),
    Role("command", "status", "CtrlStatus", "status", "controller state (active / saturated / fallback)"),
    Role("command", "echo", "EchoSampleTime", "time", "the sample time of the sensor frame used"),
)
ROLE_BY_KEY = {(r.section, r.key): r for r in ROLES}
REQUIRED_ROLES = {"sensors": ("yaw_rate", "speed", "steer_request")}  # the command needs one of its two outputs
SECTION_KEYS = ("message", "e2e", "data_id", "crc", "counter", "period_ms")
STATUS_VALUES = ("init", "active", "saturated", "fallback", "fault")  # CtrlStatus names, lower case
REQUIRED_STATUS_VALUES = ("active", "saturated", "fallback")

_DEG = math.pi / 180
# quantity -> (its SI unit as the codecs report it, {unit string as DBCs write it, lower case: factor to SI})
UNITS: dict[str, tuple[str, dict[str, float]]] = {
    "angular_rate": ("rad/s", {"rad/s": 1.0, "deg/s": _DEG, "°/s": _DEG, "degree/s": _DEG, "degrees/s": _DEG}),
    "speed": ("m/s", {"m/s": 1.0, "km/h": 1 / 3.6, "kph": 1 / 3.6, "kmh": 1 / 3.6, "mph": 0.44704}),
    "acceleration": ("m/s^2", {"m/s^2": 1.0, "m/s²": 1.0, "m/s2": 1.0, "g": 9.80665}),
    "angle": ("rad", {"rad": 1.0, "deg": _DEG, "°": _DEG, "degree": _DEG, "degrees": _DEG}),
    "force": ("N", {"n": 1.0, "kn": 1000.0}),
    "time": ("ms", {"ms": 1.0, "s": 1000.0}),  # canhil's sample times count whole milliseconds
    "status": ("", {"": 1.0}),  # raw values, translated by the status table
}


def unit_factor(quantity: str, unit: str) -> float | None:
    """The factor from ``unit`` (as a DBC writes it; case and spaces do not matter) to the quantity's SI unit,
    None for a unit this quantity does not know."""
    return UNITS[quantity][1].get(unit.strip().lower())


def unit_names(quantity: str) -> str:
    """The units a quantity accepts, for messages."""
    return ", ".join(u for u in UNITS[quantity][1] if u)


class MapSignal(NamedTuple):
    """A role as the map gives it: the DBC signal and, optionally, its unit (else the DBC's)."""

    key: str  # the map's key of it, e.g. "sensors.yaw_rate"
    role: Role
    signal: str
    unit: str | None


class MapSection(NamedTuple):
    """One control message of the map."""

    name: str  # sensors, chassis, command
    message: str
    signals: tuple[MapSignal, ...]
    e2e: str | None  # "P01", "none", None: "P01" when the DBC gives the message an E2E_DataID
    data_id: int | None  # None: the DBC's E2E_DataID
    crc: str
    counter: str
    period_ms: int | None  # None: the DBC's GenMsgCycleTime
    status_values: tuple[tuple[str, int], ...] | None  # command: raw value of each status; None: the DBC's labels

    def get(self, key: str) -> MapSignal | None:
        return next((s for s in self.signals if s.role.key == key), None)


class RoleMap(NamedTuple):
    """A network map, checked on its own (:func:`load_map`); :meth:`canhil.codec.Contract.from_map` checks it
    against its DBC. ``packaged``: the packaged network's map, whose errors name the DBC (a user's ``--dbc``)."""

    path: Path
    dbc: Path
    sections: tuple[MapSection, ...]
    restbus_periods: tuple[tuple[str, int], ...]  # message -> period (ms) for messages without a cycle time
    default_period_ms: int | None  # the period of every other message without a cycle time (None: not played)
    lines: Mapping[str, int]
    packaged: bool = False

    def section(self, name: str) -> MapSection | None:
        return next((s for s in self.sections if s.name == name), None)

    def with_dbc(self, dbc: str | os.PathLike[str] | None) -> "RoleMap":
        """The same roles on another DBC with the same control messages (``--dbc``; None: unchanged)."""
        return self if dbc is None else self._replace(dbc=Path(dbc))

    def error(self, key: str, message: str, *, dbc: bool = False) -> ParseError:
        """The error for ``key`` of this map: naming the map file, its line and the key (and with ``dbc`` the DBC
        the message is about), or for the packaged map only the DBC it was applied to (the user gave only that)."""
        if self.packaged:
            return ParseError(message, path=self.dbc)
        where = f" ({self.dbc.name})" if dbc else ""
        return ParseError(f"{key}: {message}{where}", path=self.path, line=self.line(key))

    def line(self, key: str) -> int | None:
        """The line of ``key``, or of the nearest enclosing key or table the text shows."""
        return _line(self.lines, key)

    def describe(self) -> str:
        """Where the map comes from, for summaries."""
        return "packaged canhil.toml" if self.packaged else str(self.path)


@functools.cache  # where the package is does not change while it runs; resolving it costs a few stat calls
def default_map_path() -> Path:
    """The packaged map of the packaged network: ``canhil.toml`` beside :func:`default_dbc_path`'s DBC."""
    here = Path(__file__).resolve().parents[1]
    packaged = here / "data" / "canhil.toml"
    if packaged.is_file():
        return packaged
    return here.parents[1] / "dbc" / "canhil.toml"


def load_map(path: str | os.PathLike[str] | None = None, *, dbc: str | os.PathLike[str] | None = None) -> RoleMap:
    """The map at ``path`` (None: the packaged one), on ``dbc`` instead of its own DBC when given.

    The packaged map's parse is kept in the on-disk cache, keyed by its text and this code: a start then needs
    neither tomllib (about 4 ms to import) nor the parse."""
    if path is None:
        packaged = default_map_path()
        text = packaged.read_text(encoding="utf-8")
        roles = cached("network-map", (text, str(packaged), source_digest("codec")),
                       lambda: parse_map(text, packaged)._replace(packaged=True))
        return roles.with_dbc(dbc)
    path = Path(path)
    return parse_map(read_text(path, "network map"), path).with_dbc(dbc)


# patterns of key_lines, compiled when a map is first parsed (re keeps them): a start whose packaged map comes
# from the cache parses none
_HEADER = r"\s*\[\s*([A-Za-z0-9_\-. ]+?)\s*\]"
_KEY = r"\s*([A-Za-z0-9_\-]+(?:\s*\.\s*[A-Za-z0-9_\-]+)*)\s*="
_INLINE_KEY = r"[{,]\s*([A-Za-z0-9_\-]+)\s*="


def _line(lines: Mapping[str, int], key: str) -> int | None:
    while key:
        if key in lines:
            return lines[key]
        key = key.rpartition(".")[0]
    return None


def key_lines(text: str) -> dict[str, int]:
    """The line of every key and table of a TOML text, by dotted name (``sensors.yaw_rate``, and the keys of
    an inline table on its line: ``sensors.speed.unit``). Bare keys only: the map's are."""
    lines: dict[str, int] = {}
    table = ""
    header_re, key_re, inline_re = re.compile(_HEADER), re.compile(_KEY), re.compile(_INLINE_KEY)
    for number, line in enumerate(text.splitlines(), 1):
        header = header_re.match(line)
        if header:
            table = re.sub(r"\s+", "", header.group(1))
            lines.setdefault(table, number)
            continue
        key = key_re.match(line)
        if not key:
            continue
        name = re.sub(r"\s+", "", key.group(1))
        full = f"{table}.{name}" if table else name
        lines.setdefault(full, number)
        for inner in inline_re.finditer(line, key.end()):
            lines.setdefault(f"{full}.{inner.group(1)}", number)
    return lines


def parse_map(text: str, path: Path) -> RoleMap:
    """A map from its text: every key known, every value of the right type and range (see the module)."""
    doc = parse_toml(text, path)
    lines = key_lines(text)

    def error(key: str, message: str) -> ParseError:
        return ParseError(f"{key}: {message}", path=path, line=_line(lines, key))

    known = {"dbc", "restbus", *SECTIONS}
    for key in doc:
        if key not in known:
            raise error(key, f"unknown key (known: {', '.join(sorted(known))})")
    dbc = doc.get("dbc")
    if not isinstance(dbc, str) or not dbc:
        raise error("dbc", "the map needs dbc = \"FILE.dbc\" (relative to the map)" if dbc is None
                    else f"must be a file name, got {dbc!r}")
    sections = tuple(_section(name, doc[name], error) for name in SECTIONS if name in doc)
    for name in REQUIRED_SECTIONS:
        if name not in doc:
            raise error(name, f"the map needs a [{name}] table")
    by_name = {s.name: s for s in sections}
    if by_name["command"].get("echo") is not None and by_name["sensors"].get("sample_time") is None:
        raise error("command.echo", "an echo needs the sample time it echoes (sensors.sample_time)")
    restbus = doc.get("restbus", {})
    if not isinstance(restbus, dict):
        raise error("restbus", "must be a table ([restbus])")
    for key in restbus:
        if key not in ("period_ms", "default_period_ms"):
            raise error(f"restbus.{key}", "unknown key (known: default_period_ms, period_ms)")
    periods = restbus.get("period_ms", {})
    if not isinstance(periods, dict):
        raise error("restbus.period_ms", "must be a table of message = period in ms")
    restbus_periods = tuple((name, _period(f"restbus.period_ms.{name}", value, error))
                            for name, value in periods.items())
    default = restbus.get("default_period_ms")
    default_ms = None if default is None else _period("restbus.default_period_ms", default, error)
    return RoleMap(path, (path.parent / dbc), sections, restbus_periods, default_ms, lines)


def _section(name: str, table: Any, error: Any) -> MapSection:
    if not isinstance(table, dict):
        raise error(name, f"must be a table ([{name}])")
    roles = {r.key: r for r in ROLES if r.section == name}
    for key in table:
        if key not in roles and key not in SECTION_KEYS:
            raise error(f"{name}.{key}", f"unknown key (known: {', '.join([*SECTION_KEYS, *roles])})")
    message = table.get("message")
    if not isinstance(message, str) or not message:
        raise error(f"{name}.message", "needs the message's name" if message is None
                    else f"must be a message name, got {message!r}")
    e2e = table.get("e2e")
    if e2e is not None and e2e not in E2E_PROFILES:
        raise error(f"{name}.e2e", f"must be \"P01\" or \"none\", got {e2e!r}")
    data_id = table.get("data_id")
    if data_id is not None:
        if isinstance(data_id, bool) or not isinstance(data_id, int) or not 0 <= data_id <= 0xFFFF:
            raise error(f"{name}.data_id", f"must be an E2E Data ID 0..65535, got {data_id!r}")
        if e2e == "none":
            raise error(f"{name}.data_id", "a Data ID needs e2e = \"P01\"")
    names = {}
    for key in ("crc", "counter"):
        value = table.get(key, DEFAULT_CRC if key == "crc" else DEFAULT_COUNTER)
        if not isinstance(value, str) or not value:
            raise error(f"{name}.{key}", f"must be a signal name, got {value!r}")
        if key in table and e2e == "none":
            raise error(f"{name}.{key}", "an E2E signal needs e2e = \"P01\"")
        names[key] = value
    period = table.get("period_ms")
    period_ms = None if period is None else _period(f"{name}.period_ms", period, error)
    signals, status_values = [], None
    for key, role in roles.items():
        if key not in table:
            continue
        value, where = table[key], f"{name}.{key}"
        if key == "status" and isinstance(value, dict):
            value, status_values = _status_table(where, value, error)
        elif isinstance(value, dict):
            unknown = sorted(set(value) - {"signal", "unit"})
            if unknown:
                raise error(f"{where}.{unknown[0]}", "unknown key (known: signal, unit)")
            unit = value.get("unit")
            if unit is not None and not isinstance(unit, str):
                raise error(f"{where}.unit", f"must be a unit such as \"deg/s\", got {unit!r}")
            if unit is not None and role.quantity != "status" and unit_factor(role.quantity, unit) is None:
                raise error(f"{where}.unit", f"unknown unit {unit!r} for the {role.what} "
                                             f"(known: {unit_names(role.quantity)})")
            signals.append(MapSignal(where, role, _signal_name(f"{where}.signal", value.get("signal"), error),
                                     unit))
            continue
        signals.append(MapSignal(where, role, _signal_name(where, value, error), None))
    for key in REQUIRED_ROLES.get(name, ()):
        if key not in table:
            raise error(name, f"no {key} (the {roles[key].what}): the loop needs it")
    if name == "command" and "steer_angle" not in table and "front_force" not in table:
        raise error(name, "the command needs steer_angle or front_force (or both)")
    return MapSection(name, message, tuple(signals), e2e, data_id, names["crc"], names["counter"], period_ms,
                      status_values)


def _status_table(where: str, table: dict[str, Any], error: Any) -> tuple[Any, tuple[tuple[str, int], ...]]:
    """``{ signal = "ST", active = 1, saturated = 2, fallback = 3 }`` (``init``, ``fault`` optional)."""
    unknown = sorted(set(table) - {"signal", *STATUS_VALUES})
    if unknown:
        raise error(f"{where}.{unknown[0]}", f"unknown key (known: signal, {', '.join(STATUS_VALUES)})")
    values = []
    for key in STATUS_VALUES:
        if key not in table:
            if key in REQUIRED_STATUS_VALUES:
                raise error(where, f"needs the raw value meaning {key} ({', '.join(REQUIRED_STATUS_VALUES)} "
                                   "are required)")
            continue
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise error(f"{where}.{key}", f"must be a raw value (an integer >= 0), got {value!r}")
        values.append((key.upper(), value))
    raws = [v for _, v in values]
    if len(set(raws)) != len(raws):
        raise error(where, f"two states have the same raw value: {dict(values)}")
    return table.get("signal"), tuple(values)


def _signal_name(key: str, value: Any, error: Any) -> str:
    if not isinstance(value, str) or not value:
        raise error(key, "needs a signal name" if value is None
                    else f"must be a signal name or {{ signal = \"NAME\", unit = \"UNIT\" }}, got {value!r}")
    return value


def _period(key: str, value: Any, error: Any) -> int:
    """A whole number of ms, as a DBC's GenMsgCycleTime."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 < value <= MAX_PERIOD_MS:
        raise error(key, f"must be a whole number of ms from 1 to {MAX_PERIOD_MS} (as GenMsgCycleTime), "
                         f"got {value!r}")
    return value
