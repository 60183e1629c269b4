"""Named bus configurations (TOML): the packaged ``buses.toml`` plus any file the user adds."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from canhil.errors import FileAccessError, InputError, ParseError


@dataclass(frozen=True)
class BusPreset:
    """What the vehicle ECU needs to emulate one bus."""

    name: str
    bitrate: int
    restbus: bool = False
    restbus_nodes: tuple[str, ...] = ()
    phasing: str = "random"
    seed: int = 0
    payload: str = "random"
    jitter_us: float = 0.0
    bit_error_rate: float = 0.0
    load_scale: float = 1.0  # restbus message rates × this (cycle times ÷ this)
    data_bitrate: int | None = None  # CAN FD data phase (BRS); None: the bus carries classical frames only
    description: str = ""
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        where = f"bus preset {self.name!r}" + (f" ({self.source})" if self.source else "")
        if not isinstance(self.bitrate, int) or isinstance(self.bitrate, bool) or self.bitrate <= 0:
            raise InputError(f"{where}: 'bitrate' must be a positive integer, got {self.bitrate!r}")
        if self.phasing not in ("synchronous", "random"):
            raise InputError(f"{where}: 'phasing' must be 'synchronous' or 'random', got {self.phasing!r}")
        if self.payload not in ("random", "zeros", "worst"):
            raise InputError(f"{where}: 'payload' must be 'random', 'zeros' or 'worst', got {self.payload!r}")
        if not 0.0 <= self.bit_error_rate < 1.0:
            raise InputError(f"{where}: 'bit_error_rate' must be in [0, 1), got {self.bit_error_rate!r}")
        if not (isinstance(self.load_scale, (int, float)) and 0 < self.load_scale < float("inf")):
            raise InputError(f"{where}: 'load_scale' must be a positive number, got {self.load_scale!r}")
        rate = self.data_bitrate
        if rate is not None and (not isinstance(rate, int) or isinstance(rate, bool) or rate <= 0):
            raise InputError(f"{where}: 'data_bitrate' must be a positive integer, got {rate!r}")
        if self.jitter_us < 0:
            raise InputError(f"{where}: 'jitter_us' must be non-negative, got {self.jitter_us!r}")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "source"}

    def with_bitrate(self, bitrate: int) -> BusPreset:
        """This bus at another bit rate; a CAN FD data phase keeps its ratio to it."""
        data = None if self.data_bitrate is None else self.data_bitrate * bitrate // self.bitrate
        return replace(self, bitrate=bitrate, data_bitrate=data)


_FIELDS = {f.name for f in fields(BusPreset)} - {"name", "source"}


def _parse(text: str, source: str) -> dict[str, BusPreset]:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParseError(f"not valid TOML: {exc}", path=source) from None
    presets = {}
    for name, table in doc.items():
        if not isinstance(table, dict):
            raise ParseError(f"preset {name!r} must be a table ([{name}])", path=source)
        unknown = sorted(set(table) - _FIELDS)
        if unknown:
            raise ParseError(f"preset {name!r}: unknown key(s) {', '.join(unknown)}", path=source)
        if "bitrate" not in table:
            raise ParseError(f"preset {name!r}: missing 'bitrate'", path=source)
        values = dict(table)
        if "restbus_nodes" in values:
            values["restbus_nodes"] = tuple(values["restbus_nodes"])
        try:
            presets[name] = BusPreset(name=name, source=source, **values)
        except TypeError as exc:
            raise ParseError(f"preset {name!r}: {exc}", path=source) from None
    return presets


def load_presets(extra: str | Path | None = None) -> dict[str, BusPreset]:
    """The packaged presets, overridden/extended by ``extra`` (a TOML file) when given."""
    packaged = resources.files("canhil.presets").joinpath("buses.toml")
    presets = _parse(packaged.read_text(encoding="utf-8"), "buses.toml")
    if extra is not None:
        path = Path(extra)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise FileAccessError(f"cannot read presets file {path}: {exc.strerror or exc}") from None
        presets.update(_parse(text, str(path)))
    return presets


def get_preset(name: str, extra: str | Path | None = None) -> BusPreset:
    presets = load_presets(extra)
    if name not in presets:
        raise InputError(f"unknown bus preset {name!r} (known: {', '.join(sorted(presets))})")
    return presets[name]
