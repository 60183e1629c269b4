"""Decoding a log with a DBC: one text line per frame (the ``cantools decode`` format) or one JSON object.

The text form is ``<log line> :: Name(Signal: value unit, ...)``, identical to ``cantools decode
--single-line`` for frames that decode, so tools written for one read the other. A bad CRC is shown after the
values (``!! CRC 0x12, expected 0x34``). Per message the text is produced by a generated function (payload to
text in one go, no intermediate dict): formatting is most of the cost of decoding a log.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from canhil.codec.messages import (
    MessageCodec,
    build_codecs,
    compile_function,
    payload_prologue,
    physical_expression,
    raw_expression,
)
from canhil.trace.candump import LogFrame


def _text_formatter(codec: MessageCodec):
    """``f(data) -> "Name(Sig: value unit, ...)"`` for one message, as cantools prints it."""
    if not codec.fast:
        return lambda data: format_values(codec, codec.decode(data, check=False))
    source = ["def text(data):", *payload_prologue(codec.signals)]
    namespace: dict[str, Any] = {}
    pieces = []
    for i, spec in enumerate(codec.signals):
        source.append(f"    r{i} = {raw_expression(spec)}")
        phys = physical_expression(spec, f"r{i}")
        if spec.choices:
            namespace[f"_c{i}"] = spec.choices
            value = f"(_c{i}[r{i}] if r{i} in _c{i} else {phys})"
            pieces.append(f"{_escape(spec.name)}: {{{value}}}")  # choice names carry no unit
        else:
            unit = f" {_escape(spec.unit)}" if spec.unit else ""
            pieces.append(f"{_escape(spec.name)}: {{{phys}}}{unit}")
    template = f"{_escape(codec.name)}(" + ", ".join(pieces) + ")"
    source.append(f"    return f{template!r}")
    return compile_function(source, "text", namespace)


def _escape(text: str) -> str:
    return text.replace("{", "{{").replace("}", "}}")


def format_values(codec: MessageCodec, values: dict[str, Any]) -> str:
    """The same text from decoded values (messages cantools decodes for us)."""
    parts = []
    for spec in codec.signals:
        if spec.name not in values:
            continue
        value = values[spec.name]
        label = spec.choices.get(value) if spec.choices and isinstance(value, int) else None
        if label is not None:
            parts.append(f"{spec.name}: {label}")
        else:
            parts.append(f"{spec.name}: {value}" + (f" {spec.unit}" if spec.unit else ""))
    return f"{codec.name}(" + ", ".join(parts) + ")"


@dataclass
class DecodeCounts:
    """What a decode run met: frames per outcome, for the summary line."""

    decoded: int = 0
    unknown: int = 0
    errors: Counter[str] = field(default_factory=Counter)  # "LCC_Command WRONG_CRC" → count
    other: Counter[str] = field(default_factory=Counter)  # remote / error / CAN FD frames

    def summary(self) -> str:
        parts = [f"{self.decoded} decoded", f"{self.unknown} with unknown id"]
        parts += [f"{n} {kind}" for kind, n in sorted(self.errors.items())]
        parts += [f"{n} {kind} frames" for kind, n in sorted(self.other.items())]
        return ", ".join(parts)


class Decoder:
    """Decode frames of one DBC; keeps :attr:`counts`."""

    def __init__(self, db: Any) -> None:
        self.codecs: dict[tuple[int, bool], MessageCodec] = build_codecs(db)
        self._text = {key: _text_formatter(c) for key, c in self.codecs.items()}
        self.counts = DecodeCounts()

    def text(self, frame: LogFrame) -> str:
        """The part after ``" :: "`` for one frame."""
        if frame.error:
            self.counts.other["error"] += 1
            return f"error frame (classes 0x{frame.can_id:X})"
        key = (frame.can_id, frame.extended)
        codec = self.codecs.get(key)
        if codec is None:
            self.counts.unknown += 1
            return f"Unknown frame id {frame.can_id} (0x{frame.can_id:x})"
        if frame.remote:
            self.counts.other["remote"] += 1
            return f"{codec.name} remote frame"
        problem = codec.verify(frame.data)
        if problem is None:
            self.counts.decoded += 1
            return self._text[key](frame.data)
        self.counts.errors[f"{codec.name} {problem.name}"] += 1
        if problem.name == "WRONG_LENGTH":
            return f"{codec.name}: length {len(frame.data)}, expected {codec.length}"
        expected = codec.data_id is not None and _expected_crc(codec, frame.data)
        return f"{self._text[key](frame.data)} !! CRC 0x{frame.data[0]:02X}, expected 0x{expected:02X}"

    def record(self, frame: LogFrame) -> dict[str, Any]:
        """A JSON-ready dict for one frame."""
        out: dict[str, Any] = {
            "line": frame.line, "timestamp": frame.timestamp, "channel": frame.channel, "id": frame.can_id,
            "extended": frame.extended, "kind": _kind(frame), "data": frame.data.hex().upper(),
            "message": None, "signals": None, "error": None,
        }
        codec = None if frame.error else self.codecs.get((frame.can_id, frame.extended))
        if codec is None:
            if frame.error:
                self.counts.other["error"] += 1
            else:
                self.counts.unknown += 1
            return out
        out["message"] = codec.name
        if frame.remote:
            self.counts.other["remote"] += 1
            return out
        problem = codec.verify(frame.data)
        if problem is not None:
            self.counts.errors[f"{codec.name} {problem.name}"] += 1
            out["error"] = problem.name
            if problem.name == "WRONG_LENGTH":
                return out
        else:
            self.counts.decoded += 1
        out["signals"] = codec.decode(frame.data, check=False)
        return out


def _expected_crc(codec: MessageCodec, data: bytes) -> int:
    from canhil.codec.e2e import p1_crc

    return p1_crc(codec.data_id, data[1:]) if codec.data_id is not None else 0


def _kind(frame: LogFrame) -> str:
    if frame.error:
        return "error"
    if frame.remote:
        return "remote"
    return "fd" if frame.fd_flags is not None else "data"


def text_lines(decoder: Decoder, lines: Iterable[tuple[str, LogFrame]]) -> Iterator[str]:
    """``cantools decode --single-line`` lines: the log line as read, then `` :: `` and the decoded frame."""
    text = decoder.text
    for line, frame in lines:
        yield f"{line.rstrip()} :: {text(frame)}\n"


def json_lines(decoder: Decoder, frames: Iterable[LogFrame]) -> Iterator[str]:
    for frame in frames:
        yield json.dumps(decoder.record(frame)) + "\n"
