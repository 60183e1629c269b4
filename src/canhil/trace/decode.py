"""Decoding a log with a DBC: one text line per frame (the ``cantools decode`` format) or one JSON object.

The text form is ``<log line> :: Name(Signal: value unit, ...)``, identical to ``cantools decode
--single-line`` for frames that decode, so tools written for one read the other. A bad CRC is shown after the
values (``!! CRC 0x12, expected 0x34``). Per message the text is produced by a generated function (payload to
text in one go, no intermediate dict): formatting is most of the cost of decoding a log.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from canhil.codec.messages import (
    MessageCodec,
    SignalSpec,
    build_codecs,
    compile_function,
    crc_mismatch,
    payload_prologue,
    physical_expression,
    raw_expression,
)
from canhil.trace.candump import LogFrame, format_frame, line_pattern, plain_fields
from canhil.trace.reader import LogReader

EAGER_BITS = 10  # a field this narrow has all its texts made at start-up (at most 1024 strings)
GROUP_BITS = 12  # neighbouring signals that fit in this many bits together are formatted by one lookup
LAZY_BITS = 16  # a scaled signal up to this wide has a table of texts filled as its values are met


@dataclass
class _Field:
    """Neighbouring signals read from the payload as one integer, formatted together by one table lookup."""

    source: str  # "le" or "be": which reading of the payload the signals are in
    shift: int
    end: int
    signals: list[SignalSpec]

    @property
    def width(self) -> int:
        return self.end - self.shift

    @property
    def value(self) -> str:
        """Python expression for the field's bits as an unsigned integer."""
        return f"({self.source} >> {self.shift} & {(1 << self.width) - 1})"


def _fields(signals: tuple[SignalSpec, ...]) -> list[_Field]:
    """The signals in output order, neighbours that fit in ``GROUP_BITS`` together grouped into one field."""
    out: list[_Field] = []
    for spec in signals:
        source, end = ("be" if spec.big_endian else "le"), spec.shift + spec.length
        last = out[-1] if out else None
        if last is not None and last.source == source and \
                max(last.end, end) - min(last.shift, spec.shift) <= GROUP_BITS:
            last.shift, last.end = min(last.shift, spec.shift), max(last.end, end)
            last.signals.append(spec)
        else:
            out.append(_Field(source, spec.shift, end, [spec]))
    return out


def _value_text(spec: SignalSpec, raw: str, namespace: dict[str, Any]) -> str:
    """Python expression for one signal's text after ``Name: `` from its raw value (``raw`` is a name or a
    parenthesised expression): the choice name, else the physical value and unit, as cantools prints them.

    ``!r``/``repr``: the same text as ``str`` for int and float, without ``format``'s detour (20 % faster).
    """
    phys = physical_expression(spec, raw)
    text = "f" + repr("{" + phys + "!r} " + _escape(spec.unit)) if spec.unit else f"repr({phys})"
    if not spec.choices:
        return text
    key = f"_c{len(namespace)}"
    namespace[key] = {raw_value: str(label) for raw_value, label in spec.choices.items()}
    return f"({key}[{raw}] if {raw} in {key} else {text})"


def _group_text(group: _Field, var: str, namespace: dict[str, Any]) -> str:
    """Python expression for ``"A: 1, B: ON"``, the text of all signals of ``group`` from its value ``var``."""
    parts = [repr(f"{spec.name}: ") + " + "
             + _value_text(spec, raw_expression(spec, var, spec.shift - group.shift), namespace)
             for spec in group.signals]
    return " + ', ' + ".join(parts)


def _lazy_lookup(k: int, index: str, fill: str) -> list[str]:
    """Source lines setting ``v{k}`` to ``_t{k}[index]``, computing it with ``fill`` (of ``i{k}``) on a miss."""
    return [f"    i{k} = {index}",
            f"    v{k} = _t{k}[i{k}]",
            f"    if v{k} is None:",
            f"        v{k} = _t{k}[i{k}] = {fill}"]


def _text_formatters(codec: MessageCodec, shared: dict[tuple[Any, ...], list[str | None]]):
    """``(line(data, head), text(data))`` for one message: ``line`` gives the whole output line
    ``"<head> :: Name(Sig: value unit, ...)\\n"``, ``text`` only the part after ``" :: "``. Both return None if
    the payload has the wrong length or a bad CRC.

    The functions are generated per message (see :func:`canhil.codec.messages.compile_function`) so that a
    frame becomes its text in straight-line code: one ``int.from_bytes``, the CRC as a few table lookups, and
    per signal (or group of neighbouring small signals) a shift, a mask and an index into a list of finished
    texts. ``repr`` of a float is the most expensive step of decoding a log, so:

    - fields of up to ``EAGER_BITS`` bits (flags, counters, states, a few neighbours together) get a list of
      all their texts, names included, computed at start-up;
    - wider groups of neighbours (up to ``GROUP_BITS``), and scaled signals up to ``LAZY_BITS`` bits, get a list
      of ``None`` that is filled as raw values are met: a miss costs a comparison and a store more than
      formatting without the list, a hit saves the formatting. Signals encoded alike (the four wheel speeds)
      share one list of value texts through ``shared``, so each fills it for the others;
    - wider or unscaled signals are formatted inline.
    """
    if not codec.fast:
        def text(data: bytes) -> str | None:
            return None if codec.verify(data) else format_values(codec, codec.decode(data, check=False))
        return (lambda data, head: None if (out := text(data)) is None else f"{head} :: {out}\n"), text
    namespace: dict[str, Any] = {}
    source = [f"    if len(data) != {codec.length}:", "        return None", *payload_prologue(codec.signals)]
    if codec.data_id is not None:
        source += [f"    if {crc_mismatch(codec.data_id, codec.length, namespace)}:",
                   "        return None"]
    pieces = []
    for k, group in enumerate(_fields(codec.signals)):
        spec = group.signals[0]
        single = len(group.signals) == 1
        if group.width <= EAGER_BITS:
            fill = compile_function(["def fill(i):", f"    return {_group_text(group, 'i', namespace)}"], "fill",
                                    namespace)
            namespace[f"_t{k}"] = [fill(i) for i in range(1 << group.width)]
            pieces.append(f"{{_t{k}[{group.value}]}}")
        elif not single:
            namespace[f"_t{k}"] = [None] * (1 << group.width)
            source += _lazy_lookup(k, group.value, _group_text(group, f"i{k}", namespace))
            pieces.append(f"{{v{k}}}")
        elif not spec.choices and spec.scale == 1 and not spec.offset:  # an integer: as fast as a lookup
            unit = _escape(" " + spec.unit) if spec.unit else ""
            pieces.append(f"{_escape(spec.name)}: {{{raw_expression(spec)}}}{unit}")
        elif group.width <= LAZY_BITS:
            key = (spec.length, spec.signed, spec.scale, spec.offset, spec.unit, tuple(spec.choices.items()))
            namespace[f"_t{k}"] = shared.setdefault(key, [None] * (1 << group.width))
            source += _lazy_lookup(k, group.value, _value_text(spec, raw_expression(spec, f"i{k}", 0), namespace))
            pieces.append(f"{_escape(spec.name)}: {{v{k}}}")
        else:
            source += [f"    r{k} = {raw_expression(spec)}", f"    v{k} = {_value_text(spec, f'r{k}', namespace)}"]
            pieces.append(f"{_escape(spec.name)}: {{v{k}}}")
    body = f"{_escape(codec.name)}(" + ", ".join(pieces) + ")"
    line = compile_function(["def line(data, head):", *source, f"    return f{'{head} :: ' + body + chr(10)!r}"],
                            "line", namespace)
    text = compile_function(["def text(data):", *source, f"    return f{body!r}"], "text", namespace)
    return line, text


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
        shared: dict[tuple[Any, ...], list[str | None]] = {}
        formatters = {key: _text_formatters(c, shared) for key, c in self.codecs.items()}
        self._text = {key: text for key, (_, text) in formatters.items()}
        # the line formatters keyed by the identifier as candump writes it, for decode_candump's short path
        self._by_id_line = {format_frame(c.frame_id, extended=c.extended).split("#")[0]: formatters[key][0]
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
        """``cantools decode --single-line`` text for a candump log, the hot loop of ``canhil trace decode``.

        Yields one string per chunk of the log (many lines: one write each). Each chunk is cut into lines
        by one regular expression (:func:`line_pattern`), which also picks out the identifier and the
        payload of the plain lines; a plain data frame of a known message then costs one dictionary lookup,
        ``bytes.fromhex`` and its message's generated formatter. Anything else, and any line that fails on
        the way, goes through the checked parser and :meth:`text`, which check everything and give the
        reasons.
        """
        by_id, fromhex, checked = self._by_id_line, bytes.fromhex, self._checked_line
        findall = line_pattern(channel, head=True).findall
        fast = 0  # frames decoded on the short path
        try:
            for first, lines in reader.raw_chunks():
                out: list[str] = []
                append = out.append
                slow = 0  # output lines of this chunk that took the checked path
                found = plain_fields(findall("".join(lines)), len(lines), 3)
                for number, (head, ident, body) in enumerate(found, first):
                    fmt = by_id.get(ident)
                    if fmt is not None:
                        try:
                            decoded_line = fmt(fromhex(body), head)
                        except ValueError:  # an odd number of hex digits
                            decoded_line = None
                        if decoded_line is not None:
                            append(decoded_line)
                            continue
                    slow += checked(reader, number, lines[number - first], channel, append)
                fast += len(out) - slow
                yield "".join(out)
        finally:
            reader.report.frames += fast
            self.counts.decoded += fast

    def _checked_line(self, reader: LogReader, number: int, line: str, channel: str | None,
                      append: Callable[[str], None]) -> int:
        """Parse one line with every check; append its output line if it is a frame on ``channel``.

        Returns the number of lines appended (0 or 1); counts the frame, or the bad line, in the reader.
        """
        parsed = reader.parse(number, line)
        if parsed is None:
            return 0
        reader.report.frames += 1
        if channel is not None and parsed.channel != channel:
            return 0
        append(f"{line.rstrip()} :: {self.text(parsed)}\n")
        return 1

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
