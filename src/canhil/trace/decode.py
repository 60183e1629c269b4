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
from canhil.trace.candump import LogFrame, format_frame
from canhil.trace.reader import LogReader

CACHE_LIMIT = 1 << 16  # formatted values kept per signal; a full cache is emptied and refilled


def _text_formatter(codec: MessageCodec):
    """``f(data) -> "Name(Sig: value unit, ...)"`` for one message, as cantools prints it; None if the
    payload has the wrong length or a bad CRC.

    Integers are formatted directly. Scaled values and choices are looked up per raw value in a cache that
    fills as the log is read: ``repr`` of a float is the single most expensive step of decoding a log, and
    real signals (speeds, temperatures, states) take few distinct raw values over a trace.
    """
    if not codec.fast:
        return lambda data: None if codec.verify(data) else format_values(codec, codec.decode(data, check=False))
    source = ["def text(data):", f"    if len(data) != {codec.length}:", "        return None"]
    namespace: dict[str, Any] = {"_limit": CACHE_LIMIT, "_crc_ok": codec.crc_ok}
    if codec.crc_ok is not None:
        source += ["    if not _crc_ok(data):", "        return None"]
    source += payload_prologue(codec.signals)
    pieces = []
    for i, spec in enumerate(codec.signals):
        r, v = f"r{i}", f"v{i}"
        source.append(f"    {r} = {raw_expression(spec)}")
        if not spec.choices and spec.scale == 1 and not spec.offset:
            pieces.append(f"{_escape(spec.name)}: {{{r}}}{_escape(' ' + spec.unit) if spec.unit else ''}")
            continue
        phys = physical_expression(spec, r)
        if spec.choices:  # choice names carry no unit
            namespace[f"_c{i}"] = spec.choices
            text = f"_c{i}[{r}] if {r} in _c{i} else str({phys})"
        else:
            text = "f" + repr("{" + phys + "} " + _escape(spec.unit)) if spec.unit else f"str({phys})"
        namespace[f"_s{i}"] = {}
        source += [f"    {v} = _s{i}.get({r})",
                   f"    if {v} is None:",
                   f"        if len(_s{i}) >= _limit:",
                   f"            _s{i}.clear()",
                   f"        {v} = _s{i}[{r}] = {text}"]
        pieces.append(f"{_escape(spec.name)}: {{{v}}}")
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
        # the same formatters keyed by the identifier as candump writes it, for decode_candump's short path
        self._by_id_text = {format_frame(c.frame_id, extended=c.extended).split("#")[0]: self._text[key]
                            for key, c in self.codecs.items()}
        self.counts = DecodeCounts()

    def text(self, frame: LogFrame) -> str:
        """The part after ``" :: "`` for one frame."""
        _, _, _, can_id, extended, data, remote, error, _, _, _ = frame
        fmt = self._text.get((can_id, extended))
        if fmt is not None and not (remote or error):
            out = fmt(data)
            if out is not None:
                self.counts.decoded += 1
                return out
        return self._other_text(frame)

    def decode_candump(self, reader: LogReader, channel: str | None = None) -> Iterator[str]:
        """``cantools decode --single-line`` lines for a candump log, the hot loop of ``canhil trace decode``.

        A plain data frame of a known message is decoded straight from its text (no :class:`LogFrame`, one
        dictionary lookup on the identifier text); anything else, and any line that fails on the way, goes
        through the checked parser and :meth:`text`, which check everything and give the reasons.
        """
        by_id, fromhex, text = self._by_id_text, bytes.fromhex, self.text
        frames = decoded = 0
        for number, line in reader.raw_lines():
            parts = line.split()
            if len(parts) == 3:
                stamp, chan, frame = parts
                ident, _, body = frame.partition("#")
                fmt = by_id.get(ident)
                if fmt is not None and stamp[0] == "(" and stamp[-1] == ")" and (channel is None or chan == channel):
                    try:
                        t = float(stamp[1:-1])
                        out = fmt(fromhex(body)) if t - t == 0.0 else None  # t - t is nan for inf and nan
                    except ValueError:
                        out = None
                    if out is not None:
                        frames += 1
                        decoded += 1
                        yield f"{line.rstrip()} :: {out}\n"
                        continue
            parsed = reader.parse(number, line)
            if parsed is None:
                continue
            frames += 1
            if channel is None or parsed.channel == channel:
                yield f"{line.rstrip()} :: {text(parsed)}\n"
        reader.report.frames += frames
        self.counts.decoded += decoded

    def _other_text(self, frame: LogFrame) -> str:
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
        assert problem is not None  # text() has decoded every frame that passes
        self.counts.errors[f"{codec.name} {problem.name}"] += 1
        if problem.name == "WRONG_LENGTH":
            return f"{codec.name}: length {len(frame.data)}, expected {codec.length}"
        values = format_values(codec, codec.decode(frame.data, check=False))
        return f"{values} !! CRC 0x{frame.data[0]:02X}, expected 0x{_expected_crc(codec, frame.data):02X}"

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
