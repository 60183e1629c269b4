"""Named bus configurations (TOML): the packaged ``buses.toml`` plus any file the user adds."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from canhil.bus.units import check_bitrate
from canhil.cache import cached, source_digest
from canhil.errors import InputError, ParseError
from canhil.files import parse_toml, read_text
from canhil.record import Frozen


class BusPreset(Frozen):
    """What the vehicle ECU needs to emulate one bus."""

    __slots__ = _fields = ("name", "bitrate", "restbus", "restbus_nodes", "phasing", "seed", "payload", "jitter_us",
                           "bit_error_rate", "load_scale", "data_bitrate", "description", "source")
    _not_compared = ("source",)
    name: str
    bitrate: int
    restbus: bool
    restbus_nodes: tuple[str, ...]
    phasing: str
    seed: int
    payload: str
    jitter_us: float
    bit_error_rate: float
    load_scale: float  # restbus message rates × this (cycle times ÷ this)
    data_bitrate: int | None  # CAN FD data phase (BRS); None: the bus carries classical frames only
    description: str
    source: str  # where it was read (for messages); not compared

    def __init__(self, name: str, bitrate: int, restbus: bool = False, restbus_nodes: tuple[str, ...] = (),
                 phasing: str = "random", seed: int = 0, payload: str = "random", jitter_us: float = 0.0,
                 bit_error_rate: float = 0.0, load_scale: float = 1.0, data_bitrate: int | None = None,
                 description: str = "", source: str = "") -> None:
        self._assign(locals())
        self._check()

    def _check(self) -> None:
        where = f"bus preset {self.name!r}" + (f" ({self.source})" if self.source else "")
        try:
            check_bitrate(self.bitrate)
        except InputError as exc:
            raise InputError(f"{where}: 'bitrate': {exc}") from None
        if self.phasing not in ("synchronous", "random"):
            raise InputError(f"{where}: 'phasing' must be 'synchronous' or 'random', got {self.phasing!r}")
        if self.payload not in ("random", "zeros", "worst"):
            raise InputError(f"{where}: 'payload' must be 'random', 'zeros' or 'worst', got {self.payload!r}")
        for key in ("jitter_us", "bit_error_rate"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"{where}: {key!r} must be a finite number, got {value!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise InputError(f"{where}: 'seed' must be a whole number, got {self.seed!r}")
        if not all(isinstance(n, str) for n in self.restbus_nodes):
            raise InputError(f"{where}: 'restbus_nodes' must be a list of node names, got {self.restbus_nodes!r}")
        if not 0.0 <= self.bit_error_rate < 1.0:
            raise InputError(f"{where}: 'bit_error_rate' must be in [0, 1), got {self.bit_error_rate!r}")
        if (isinstance(self.load_scale, bool) or not isinstance(self.load_scale, (int, float))
                or not 0 < self.load_scale <= 100):
            raise InputError(f"{where}: 'load_scale' must be a number above 0 and at most 100, "
                             f"got {self.load_scale!r}")
        if self.data_bitrate is not None:
            try:
                check_bitrate(self.data_bitrate)
            except InputError as exc:
                raise InputError(f"{where}: 'data_bitrate': {exc}") from None
        if not 0 <= self.jitter_us <= 1e7:
            raise InputError(f"{where}: 'jitter_us' must be from 0 to 1e7 µs, got {self.jitter_us!r}")

    def to_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self._fields if name != "source"}

    def with_bitrate(self, bitrate: int) -> BusPreset:
        """This bus at another bit rate; a CAN FD data phase keeps its ratio to it."""
        data = None if self.data_bitrate is None else self.data_bitrate * bitrate // self.bitrate
        return self.replace(bitrate=bitrate, data_bitrate=data)


_FIELDS = set(BusPreset._fields) - {"name", "source"}

# The name of no preset: a real bus, whose own timing the loop sees (``canhil vehicle --bus wire``). Reserved, so
# that a presets file cannot make it mean an emulated bus.
WIRE = "wire"
WIRE_NOT_EMULATED = (f"bus {WIRE!r} is a real bus with its own timing, not an emulated preset: only canhil vehicle "
                     "and canhil run can run on it (with --interface and --channel of a real bus)")


def _parse(text: str, source: str) -> dict[str, BusPreset]:
    doc = parse_toml(text, source)
    presets = {}
    for name, table in doc.items():
        if not isinstance(table, dict):
            raise ParseError(f"preset {name!r} must be a table ([{name}])", path=source)
        if name == WIRE:
            raise ParseError(f"preset name {WIRE!r} is reserved for a real bus's own timing (--bus {WIRE})",
                             path=source)
        unknown = sorted(set(table) - _FIELDS)
        if unknown:
            raise ParseError(f"preset {name!r}: unknown key(s) {', '.join(unknown)}", path=source)
        if "bitrate" not in table:
            raise ParseError(f"preset {name!r}: missing 'bitrate'", path=source)
        values = dict(table)
        if "restbus_nodes" in values:
            if not isinstance(values["restbus_nodes"], list):
                raise ParseError(f"preset {name!r}: 'restbus_nodes' must be a list of node names", path=source)
            values["restbus_nodes"] = tuple(values["restbus_nodes"])
        if not isinstance(values.get("restbus", False), bool):
            raise ParseError(f"preset {name!r}: 'restbus' must be true or false", path=source)
        try:
            presets[name] = BusPreset(name=name, source=source, **values)
        except TypeError as exc:
            raise ParseError(f"preset {name!r}: {exc}", path=source) from None
    return presets


def load_presets(extra: str | Path | None = None) -> dict[str, BusPreset]:
    """The packaged presets, overridden/extended by ``extra`` (a TOML file) when given."""
    presets = _packaged()
    if extra is not None:
        presets.update(_parse(read_text(extra, "presets file"), str(extra)))
    return presets


def _packaged() -> dict[str, BusPreset]:
    """The presets of the packaged ``buses.toml``, from the on-disk cache when this text was parsed before by
    this code: most starts then need neither tomllib (about 4 ms to import) nor the parse."""
    packaged = Path(__file__).with_name("buses.toml")  # not importlib.resources: its readers import zipfile
    text = packaged.read_text(encoding="utf-8")
    return cached("bus-presets", (text, source_digest("bus")), lambda: _parse(text, "buses.toml"))


def get_preset(name: str, extra: str | Path | None = None) -> BusPreset:
    if name == WIRE:
        raise InputError(WIRE_NOT_EMULATED)
    presets = load_presets(extra)
    if name not in presets:
        raise InputError(f"unknown bus preset {name!r} (known: {', '.join(sorted(presets))})")
    return presets[name]
