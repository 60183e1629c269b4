"""Decoding a log with a DBC: one text line per frame (the ``cantools decode`` format) or one JSON object.

The text form is ``<log line> :: Name(Signal: value unit, ...)``, identical to ``cantools decode
--single-line`` for frames that decode, so tools written for one read the other. A bad CRC is shown after the
values (``!! CRC 0x12, expected 0x34``). Per message the text is produced by a generated function (payload to
text in one go, no intermediate dict): formatting is most of the cost of decoding a log.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cantools
from cantools.database.conversion import BaseConversion, IdentityConversion
from cantools.database.namedsignalvalue import NamedSignalValue

from canhil.bus.candump import CAN_EFF_MASK, CAN_SFF_MASK, LogFrame, format_frame, line_pattern, plain_fields
from canhil.codec.e2e import E2EStatus, p1_crc
from canhil.codec.messages import (
    MessageCodec,
    SignalSpec,
    build_codecs,
    compile_function,
    crc_mismatch,
    raw_expression,
)
from canhil.trace.reader import LogReader, split_lines

if TYPE_CHECKING:
    from cantools.database import Database

EAGER_BITS = 10  # a field this narrow has all its texts made at start-up (at most 1024 strings)
GROUP_BITS = 12  # neighbouring signals that fit in this many bits together are formatted by one lookup
MAX_CACHED_TEXTS = 1 << 19  # texts of signal values kept per decoder (about 60 MB at most)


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


@dataclass(frozen=True)
class Style:
    """How a decoded frame is written: ``cantools decode`` text or a JSON object; with ``choices`` a value
    that has a label in the DBC is written as the label (cantools' ``decode_choices``), else as its number."""

    json: bool = False
    choices: bool = True


TEXT = Style()


@dataclass(frozen=True)
class _Signal:
    """One signal as formatting needs it: its bits, cantools' scaling, unit and labels (by raw value)."""

    spec: SignalSpec
    scale: float
    offset: float
    identity: bool  # cantools returns the raw integer itself
    unit: str | None
    labels: dict[int, str]

    @classmethod
    def of(cls, spec: SignalSpec, sig: Any) -> _Signal:
        conv = BaseConversion.factory(sig.scale, sig.offset, None, sig.is_float)
        labels = {int(raw): str(label) for raw, label in (sig.choices or {}).items()}
        return cls(spec, conv.scale, conv.offset, isinstance(conv, IdentityConversion), sig.unit, labels)

    def physical(self, raw: str) -> str:
        """Python expression for the physical value: ``raw * scale + offset`` with cantools' own operands (so
        integer scalings stay integers, and ``+ offset`` turns a -0.0 into 0.0 as it does in cantools)."""
        return raw if self.identity else f"({raw} * {self.scale!r} + {self.offset!r})"

    def finite(self) -> bool:
        """True when every raw value scales to a finite number (then JSON needs no special case)."""
        lo, hi = (-(1 << (self.spec.length - 1)), 1 << self.spec.length) if self.spec.signed else \
            (0, 1 << self.spec.length)
        return all(math.isfinite(float(r) * self.scale + self.offset) for r in (lo, hi))


JSON_SEPARATORS = (",", ":")  # compact JSON: a third less to write than json.dumps' default


def _prefix(sig: _Signal, style: Style) -> str:
    return json.dumps(sig.spec.name) + ":" if style.json else f"{sig.spec.name}: "


def _separator(style: Style) -> str:
    return JSON_SEPARATORS[0] if style.json else ", "


def _value_text(sig: _Signal, raw: str, namespace: dict[str, Any], style: Style) -> str:
    """Python expression for one signal's text after its name, from its raw value (``raw`` is a name or a
    parenthesised expression): the label looked up by raw value, else the physical value (and the unit in
    text), exactly as cantools formats them.

    ``!r`` in an f-string: the same text as ``str`` for int and float, without ``format``'s detour (20 %
    faster) and without a call of ``repr`` (another 30 %).
    """
    phys = sig.physical(raw)
    unit = "" if style.json or sig.unit is None else " " + _escape(sig.unit)
    text = "f" + repr("{" + phys + "!r}" + unit)
    if not (style.choices and sig.labels):
        return text
    key = f"_c{len(namespace)}"
    namespace[key] = {r: json.dumps(label) if style.json else label for r, label in sig.labels.items()}
    return f"({key}[{raw}] if {raw} in {key} else {text})"


def _group_text(group: _Field, signals: dict[str, _Signal], var: str, namespace: dict[str, Any],
                style: Style) -> str:
    """Python expression for ``"A: 1, B: ON"``, the text of all signals of ``group`` from its value ``var``."""
    parts = []
    for spec in group.signals:
        sig = signals[spec.name]
        raw = raw_expression(spec, var, spec.shift - group.shift)
        parts.append(repr(_prefix(sig, style)) + " + " + _value_text(sig, raw, namespace, style))
    return f" + {_separator(style)!r} + ".join(parts)


def _cached_lookup(k: int, index: str) -> list[str]:
    """Source lines setting ``v{k}`` to the text cached in ``_t{k}`` for ``index``, made by ``_f{k}`` on a miss."""
    return [f"    i{k} = {index}",
            f"    v{k} = _t{k}.get(i{k})",
            f"    if v{k} is None:",
            f"        v{k} = _f{k}(i{k})"]


def _cache_filler(texts: dict[int, str], make: Callable[[int], str], budget: list[int]) -> Callable[[int], str]:
    """``make`` that also keeps what it made in ``texts`` while the decoder's ``budget`` of cached texts lasts
    (so a log of random values cannot grow the memory without bound)."""
    def fill(raw: int) -> str:
        text = make(raw)
        if budget[0] > 0:
            budget[0] -= 1
            texts[raw] = text
        return text

    return fill


def generated(codec: MessageCodec) -> bool:
    """Whether a message's frames are formatted by generated code (else through cantools' decode): not for
    float or multiplexed signals, signals that overlap or do not fit in the message (cantools refuses every
    frame of such a message) or scalings that can overflow to infinity."""
    bits = 8 * codec.length
    used = 0  # the payload bits taken so far, numbered as in the little-endian reading
    for sig in _signals(codec).values():
        spec = sig.spec
        if not (codec.fast and 0 <= spec.shift and spec.shift + spec.length <= bits and sig.finite()):
            return False
        mask = spec.mask << spec.shift
        if spec.big_endian:
            mask = int.from_bytes(mask.to_bytes(codec.length, "big"), "little")
        if used & mask:  # overlapping signals (loaded with --no-strict): cantools refuses every frame
            return False
        used |= mask
    return True


def _signals(codec: MessageCodec) -> dict[str, _Signal]:
    return {spec.name: _Signal.of(spec, sig) for spec, sig in zip(codec.signals, codec.message.signals)}


def _prologue(codec: MessageCodec) -> list[str]:
    """Source lines that check the hex payload's length and read it into the integers the signals are cut
    from: ``le`` (the bytes little-endian), ``be`` (big-endian: the hex digits as they are) and ``data`` (the
    bytes, for the CRC)."""
    lines = [f"    if len(hexdata) != {2 * codec.length}:", "        return None"]
    need_le = any(not s.big_endian for s in codec.signals)
    if need_le or codec.data_id is not None:
        lines.append("    data = _fromhex(hexdata)")
    if need_le:
        lines.append("    le = _from(data, 'little')")
    if any(s.big_endian for s in codec.signals):
        lines.append("    be = int(hexdata, 16)")  # the hex digits are checked: no sign, '_' or '0x' in them
    return lines


Shared = dict[tuple[Any, ...], tuple[dict[int, str], Callable[[int], str]]]


def _formatter(codec: MessageCodec, shared: Shared, budget: list[int], style: Style):
    """The output line of one frame of a message, or None if the payload has the wrong length or a bad CRC.

    ``line(number, fields)`` with the line's number and the fields :func:`line_pattern` found in it gives, for
    text, ``"<head> :: Name(Sig: value unit, ...)\n"``, for JSON the object of :meth:`Decoder.record` for the
    frame and a newline. The payload is the hex digits ``hexdata`` (upper case for JSON, which copies it).

    The function is generated per message (see :func:`canhil.codec.messages.compile_function`) so that a
    frame becomes its text in straight-line code: one ``int.from_bytes``, the CRC as a few table lookups, and
    per signal (or group of neighbouring small signals) a shift, a mask and a lookup of a finished text.
    ``repr`` of a float is the most expensive step of decoding a log, so:

    - fields of up to ``EAGER_BITS`` bits (flags, counters, states, a few neighbours together) get a list of
      all their texts, names included, computed at start-up;
    - wider groups of neighbours (up to ``GROUP_BITS``), and scaled or labelled signals of any width, get a
      dict of the texts of the raw values met so far (a recorded signal comes back to its values; at most
      ``budget`` texts are kept over all messages). Signals encoded alike (the four wheel speeds) share one
      dict through ``shared``, so each fills it for the others;
    - unscaled integers are formatted inline (as fast as a lookup).
    """
    signals = _signals(codec)
    namespace: dict[str, Any] = {"_fromhex": bytes.fromhex}
    source = _prologue(codec)
    if codec.data_id is not None:
        source += [f"    if {crc_mismatch(codec.data_id, codec.length, namespace)}:",
                   "        return None"]
    pieces = []
    for k, group in enumerate(_fields(codec.signals)):
        spec = group.signals[0]
        sig = signals[spec.name]
        prefix = _escape(_prefix(sig, style))
        if group.width <= EAGER_BITS:
            fill = _maker(_group_text(group, signals, "i", namespace, style), namespace)
            namespace[f"_t{k}"] = [fill(i) for i in range(1 << group.width)]
            pieces.append(f"{{_t{k}[{group.value}]}}")
            continue
        if len(group.signals) > 1:
            key: tuple[Any, ...] = (id(codec), k)  # a group is its message's own
            text = _group_text(group, signals, "i", namespace, style)
        elif sig.identity and not (style.choices and sig.labels):  # an integer: as fast as a lookup
            unit = _escape(" " + sig.unit) if sig.unit is not None and not style.json else ""
            pieces.append(f"{prefix}{{{raw_expression(spec)}}}{unit}")
            continue
        else:
            key = (style, spec.length, spec.signed, sig.scale, sig.offset, sig.identity, sig.unit,
                   tuple(sig.labels.items()) if style.choices else ())
            text = _value_text(sig, raw_expression(spec, "i", 0), namespace, style)
        if key not in shared:
            texts: dict[int, str] = {}
            shared[key] = texts, _cache_filler(texts, _maker(text, namespace), budget)
        namespace[f"_t{k}"], namespace[f"_f{k}"] = shared[key]
        source += _cached_lookup(k, group.value)
        pieces.append(f"{prefix if len(group.signals) == 1 else ''}{{v{k}}}")
    if style.json:
        head = _escape(json.dumps({"id": codec.frame_id, "extended": codec.extended, "kind": "data"},
                                  separators=JSON_SEPARATORS)[1:-1])
        body = ('{{"line":{number},"timestamp":{timestamp},"channel":"{channel}",' + head
                + ',"data":"{hexdata}","message":' + _escape(json.dumps(codec.name)) + ',"signals":{{'
                + ",".join(pieces) + '}},"nonfinite":null,"error":null}}\n')
        return compile_function(["def line(number, fields):", *_JSON_FIELDS, *source,
                                 f"    return f{body!r}"], "line", namespace)
    body = "{head} :: " + _escape(codec.name) + "(" + ", ".join(pieces) + ")\n"
    return compile_function(["def line(number, fields):", *_TEXT_FIELDS, *source, f"    return f{body!r}"], "line",
                            namespace)


# what a formatter takes from the fields line_pattern gives for a line: see Decoder.decode_candump
_TEXT_FIELDS = ["    head, _, hexdata = fields"]
_JSON_FIELDS = ["    timestamp, channel, _, hexdata = fields"]


def _maker(text: str, namespace: dict[str, Any]) -> Callable[[int], str]:
    """The function of ``i`` that evaluates the text expression ``text``."""
    return compile_function(["def make(i):", f"    return {text}"], "make", namespace)


def _escape(text: str) -> str:
    return text.replace("{", "{{").replace("}", "}}")


def format_values(codec: MessageCodec, values: dict[str, Any]) -> str:
    """``Name(Sig: value unit, ...)`` from cantools' decoded values, as ``cantools decode`` prints them."""
    parts = []
    for sig in codec.message.signals:
        if sig.name not in values:
            continue
        value = values[sig.name]
        if sig.unit is None or isinstance(value, (NamedSignalValue, str)):
            parts.append(f"{sig.name}: {value}")
        else:
            parts.append(f"{sig.name}: {value} {sig.unit}")
    return f"{codec.name}(" + ", ".join(parts) + ")"


def json_values(values: dict[str, Any]) -> tuple[dict[str, Any], dict[str, str] | None]:
    """(signals, nonfinite) for a JSON record: labels as strings; NaN and infinities, which JSON cannot
    hold, as null in ``signals`` and their value as text (``"nan"``, ``"inf"``, ``"-inf"``) in ``nonfinite``."""
    out: dict[str, Any] = {}
    nonfinite: dict[str, str] | None = None
    for name, value in values.items():
        if isinstance(value, NamedSignalValue):
            value = str(value)
        elif isinstance(value, float) and not math.isfinite(value):
            nonfinite = nonfinite or {}
            nonfinite[name] = repr(value)
            value = None
        out[name] = value
    return out, nonfinite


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
    """Decode frames of one DBC in one :class:`Style`; keeps :attr:`counts`."""

    def __init__(self, db: Database, style: Style = TEXT) -> None:
        self.codecs: dict[tuple[int, bool], MessageCodec] = build_codecs(db)
        self.style = style
        self.cached_texts: Shared = {}  # the signal texts made so far, by signal encoding
        budget = [MAX_CACHED_TEXTS]
        self._fast = {key: _formatter(c, self.cached_texts, budget, style)
                      for key, c in self.codecs.items() if generated(c)}
        # the formatters keyed by the identifier as candump writes it, for the short path of decode_candump
        self._by_id: dict[str, Callable[..., str | None] | None] = {
            format_frame(c.frame_id, extended=c.extended).split("#")[0]: self._fast[key]
            for key, c in self.codecs.items() if key in self._fast}
        self.counts = DecodeCounts()
        self._fast_unknown = [0]  # frames of unknown identifiers on decode_candump's short path

    def _unknown_formatter(self, ident: str) -> Callable[..., str | None] | None:
        """The short path's formatter for an identifier the DBC does not know (its text is the same for every
        frame); None for an identifier out of range or with flag bits (the checked path says why) and for the
        messages the generated formatters leave to cantools."""
        can_id, extended = int(ident, 16), len(ident) == 8
        if can_id > (CAN_EFF_MASK if extended else CAN_SFF_MASK) or (can_id, extended) in self.codecs:
            return None  # flags or out of range; or a message cantools decodes
        source = ["    if len(hexdata) > 16 or len(hexdata) & 1:", "        return None", "    _n[0] += 1"]
        if self.style.json:
            head = _escape(json.dumps({"id": can_id, "extended": extended, "kind": "data"},
                                      separators=JSON_SEPARATORS)[1:-1])
            body = ('{{"line":{number},"timestamp":{timestamp},"channel":"{channel}",' + head
                    + ',"data":"{hexdata}","message":null,"signals":null,"nonfinite":null,"error":null}}\n')
            source = ["def line(number, fields):", *_JSON_FIELDS, *source]
        else:
            body = "{head} :: " + _escape(f"Unknown frame id {can_id} (0x{can_id:x})") + "\n"
            source = ["def line(number, fields):", *_TEXT_FIELDS, *source]
        return compile_function([*source, f"    return f{body!r}"], "line", {"_n": self._fast_unknown})

    def _formatter_of(self, ident: str) -> Callable[..., str | None] | None:
        """The short path's formatter for a candump identifier (``""``: the line is not a plain frame)."""
        fmt = self._by_id[ident] = self._unknown_formatter(ident) if ident else None
        return fmt

    def text(self, frame: LogFrame) -> str:
        """The part after ``" :: "`` for one frame (text style)."""
        _, _, _, can_id, extended, data, remote, error, _, _, _ = frame
        key = (can_id, extended)
        fmt = self._fast.get(key)
        if fmt is not None and not (remote or error):
            out = fmt(0, ("", "", data.hex()))
            if out is not None:
                self.counts.decoded += 1
                return out[4:-1]  # without the " :: " after the empty head and the line end
        codec = self._codec(frame)
        if codec is None:
            return f"error frame (classes 0x{frame.can_id:X})" if frame.error else \
                f"Unknown frame id {frame.can_id} (0x{frame.can_id:x})"
        if frame.remote:
            return f"{codec.name} remote frame"
        problem, values = self._decode(codec, frame.data)
        if values is None:
            return f"{codec.name}: {problem}"
        text = format_values(codec, values)
        if problem == "WRONG_CRC":
            text += f" !! CRC 0x{frame.data[0]:02X}, expected 0x{_expected_crc(codec, frame.data):02X}"
        return text

    def _codec(self, frame: LogFrame) -> MessageCodec | None:
        """The frame's message, counting error frames, unknown identifiers and remote frames."""
        codec = None if frame.error else self.codecs.get((frame.can_id, frame.extended))
        if codec is None:
            if frame.error:
                self.counts.other["error"] += 1
            else:
                self.counts.unknown += 1
        elif frame.remote:
            self.counts.other["remote"] += 1
        return codec

    def _decode(self, codec: MessageCodec, data: bytes) -> tuple[str | None, dict[str, Any] | None]:
        """(problem, values) through cantools' decode: problem is None, ``WRONG_CRC`` (values still given),
        ``WRONG_LENGTH`` or cantools' reason (no values); counted either way."""
        status = codec.verify(data)
        if status is E2EStatus.WRONG_LENGTH:
            self.counts.errors[f"{codec.name} WRONG_LENGTH"] += 1
            return f"length {len(data)}, expected {codec.length}", None
        try:
            values = codec.message.decode(data, decode_choices=self.style.choices, scaling=True,
                                          allow_truncated=False, allow_excess=False)
        except cantools.database.DecodeError as exc:  # e.g. a multiplexer value the DBC does not define
            self.counts.errors[f"{codec.name} DECODE_ERROR"] += 1
            return str(exc), None
        if status is not None:
            self.counts.errors[f"{codec.name} {status.name}"] += 1
            return status.name, values
        self.counts.decoded += 1
        return None, values

    def decode_candump(self, reader: LogReader, channel: str | None = None) -> Iterator[str]:
        """The output of ``canhil trace decode`` for a candump log, the hot loop: text as ``cantools decode
        --single-line`` prints it, or JSON lines as :meth:`record` gives them.

        Yields one string per chunk of the log (many lines: one write each). Each chunk is cut into lines
        by one regular expression (:func:`line_pattern`), which also picks out the fields of the plain lines;
        a plain data frame of a known message then costs one dictionary lookup, ``bytes.fromhex`` and its
        message's generated formatter. Anything else, and any line that fails on the way, goes through the
        checked parser and :meth:`text` or :meth:`record`, which check everything and give the reasons.
        """
        by_id, checked, formatter_of = self._by_id, self._checked_line, self._formatter_of
        as_json = self.style.json
        findall = line_pattern(channel, head=not as_json, json=as_json).findall
        fast = 0  # frames decoded on the short path
        try:
            for first, text, lines in reader.text_chunks():
                out: list[str] = []
                append = out.append
                slow = 0  # output lines of this chunk that took the checked path
                split = None  # the chunk's lines, for the checked path
                found = plain_fields(findall(text), lines, 4 if as_json else 3)
                for number, fields in enumerate(found, first):
                    try:
                        fmt = by_id[fields[-2]]
                    except KeyError:
                        fmt = formatter_of(fields[-2])
                    if fmt is not None:
                        decoded_line = fmt(number, fields)
                        if decoded_line is not None:
                            append(decoded_line)
                            continue
                    if split is None:
                        split = split_lines(text)
                    slow += checked(reader, number, split[number - first], channel, append)
                fast += len(out) - slow
                yield "".join(out)
        finally:
            reader.report.frames += fast
            self.counts.decoded += fast - self._fast_unknown[0]
            self.counts.unknown += self._fast_unknown[0]
            self._fast_unknown[0] = 0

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
        append(self.output(line, parsed))
        return 1

    def output(self, line: str, frame: LogFrame) -> str:
        """The output line of one frame read from ``line``."""
        if self.style.json:
            return json.dumps(self.record(frame), separators=JSON_SEPARATORS) + "\n"
        return f"{line.rstrip()} :: {self.text(frame)}\n"

    def record(self, frame: LogFrame) -> dict[str, Any]:
        """A JSON-ready dict for one frame: ``signals`` as :func:`json_values` gives them, ``error`` the reason
        a frame of a known message was not decoded (or ``WRONG_CRC``, with its values)."""
        out: dict[str, Any] = {
            "line": frame.line, "timestamp": frame.timestamp if math.isfinite(frame.timestamp) else None,
            "channel": frame.channel, "id": frame.can_id,
            "extended": frame.extended, "kind": _kind(frame), "data": frame.data.hex().upper(),
            "message": None, "signals": None, "nonfinite": None, "error": None,
        }
        codec = self._codec(frame)
        if codec is None:
            return out
        out["message"] = codec.name
        if frame.remote:
            return out
        problem, values = self._decode(codec, frame.data)
        out["error"] = problem
        if values is not None:
            out["signals"], out["nonfinite"] = json_values(values)
        return out


def _expected_crc(codec: MessageCodec, data: bytes) -> int:
    return p1_crc(codec.data_id, data[1:]) if codec.data_id is not None else 0


def _kind(frame: LogFrame) -> str:
    if frame.error:
        return "error"
    if frame.remote:
        return "remote"
    return "fd" if frame.fd_flags is not None else "data"


def output_lines(decoder: Decoder, lines: Iterable[tuple[str, LogFrame]]) -> Iterator[str]:
    """Output lines for (line as read, frame) pairs: the checked path, for any log format."""
    output = decoder.output
    for line, frame in lines:
        yield output(line, frame)
