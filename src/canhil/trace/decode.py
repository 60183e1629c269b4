"""Decoding a log with a DBC: one text line per frame (the ``cantools decode`` format) or one JSON object.

The text form is ``<log line> :: Name(Signal: value unit, ...)``, identical to ``cantools decode
--single-line`` for frames that decode, so tools written for one read the other. A bad CRC is shown after the
values (``!! CRC 0x12, expected 0x34``). As ``cantools decode`` does, a frame with an 8-digit (extended)
identifier that no extended message has is decoded as the standard message of that identifier (some loggers
write every identifier with 8 digits), and counted apart so that the command can say so; with ``lenient``
(``--no-strict``) a frame shorter or longer than its message is decoded as far as it goes, as ``cantools decode
--no-strict`` does (the signals it holds; excess bytes ignored), and counted as ``WRONG_LENGTH``.

The plain lines of a candump log are decoded by compiled code (:mod:`canhil._tracecore`, payload to text in one
go) from a description of each message made here: parsing and formatting are most of the cost of decoding a
log, and Python's per-line overhead was most of that.
"""

from __future__ import annotations

import codecs
import functools
import json
import math
import operator
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

from canhil._tracecore import Formatter
from canhil.bus.candump import CAN_EFF_MASK, CAN_SFF_MASK, LogFrame
from canhil.codec.e2e import CRC8_TABLE, E2EStatus, p1_crc
from canhil.codec.messages import MessageCodec, SignalSpec, build_codecs
from canhil.codec.network import Network
from canhil.trace.reader import LogReader, split_lines

if TYPE_CHECKING:
    from cantools.database import Database


class Style(NamedTuple):
    """How a decoded frame is written: ``cantools decode`` text or a JSON object; with ``choices`` a value
    that has a label in the DBC is written as the label (cantools' ``decode_choices``), else as its number."""

    json: bool = False
    choices: bool = True


TEXT = Style()


class _Signal(NamedTuple):
    """One signal as formatting needs it: its bits, cantools' scaling, unit and labels (by raw value)."""

    spec: SignalSpec
    scale: float
    offset: float
    identity: bool  # cantools returns the raw integer itself
    unit: str | None
    labels: dict[int, str]

    @classmethod
    def of(cls, spec: SignalSpec, sig: Any) -> _Signal:
        scale, offset, identity = conversion(sig.scale, sig.offset, sig.is_float)
        labels = {int(raw): str(label) for raw, label in (sig.choices or {}).items()}
        return cls(spec, scale, offset, identity, sig.unit, labels)

    def finite(self) -> bool:
        """True when every raw value scales to a finite number (then JSON needs no special case)."""
        lo, hi = (-(1 << (self.spec.length - 1)), 1 << self.spec.length) if self.spec.signed else \
            (0, 1 << self.spec.length)
        return all(math.isfinite(float(r) * self.scale + self.offset) for r in (lo, hi))


def conversion(scale: Any, offset: Any, is_float: bool) -> tuple[Any, Any, bool]:
    """(scale, offset, identity) of a signal as cantools' ``BaseConversion.factory`` makes its conversion, whose
    operands decide what cantools' decode returns: the raw value itself for 1 and 0 (``identity``), int
    operands when both are whole numbers on an integer signal (the values stay ints), else the DBC's numbers.
    Written out here so that a network (:mod:`canhil.codec.network`) is described without importing cantools;
    a test checks it against the factory."""
    if scale == 1 and offset == 0:
        return 1, 0, True
    if not is_float and _whole(scale) and _whole(offset):
        return int(scale), int(offset), False
    return scale, offset, False


def _whole(x: Any) -> bool:
    return isinstance(x, int) or x.is_integer()


JSON_SEPARATORS = (",", ":")  # compact JSON: a third less to write than json.dumps' default


def _prefix(sig: _Signal, style: Style, first: bool) -> str:
    """What comes before a signal's value: the separator after the signal before it, and its name."""
    separator = "" if first else "," if style.json else ", "
    return separator + (json.dumps(sig.spec.name) + ":" if style.json else f"{sig.spec.name}: ")


def generated(codec: MessageCodec) -> bool:
    """Whether a message's frames can be formatted by the compiled formatter (else through cantools' decode): not for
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


REFUSED = "unpacking failed"  # the reason cantools' decode gives for every frame of a message that refused() finds


def refused(codec: MessageCodec) -> bool:
    """Whether cantools' decode refuses every frame of the message's length with :data:`REFUSED`: its
    signals overlap, or lie outside the message, among the big-endian or among the little-endian ones.

    cantools unpacks each byte order's signals with one bitstruct format, laid out signal after signal in
    their order with padding between them (``create_encode_decode_formats``): where a signal begins before the
    one before it ends there is no padding, the format is longer than the message and bitstruct refuses every
    payload, whatever its bytes, before anything else is looked at. The two formats' lengths are computed
    here as cantools lays them out (without cantools: a network has the same signals); a test checks this
    against cantools' decode on every message of the corpus. Not for multiplexed messages (more formats)."""
    signals = codec.message.signals
    if getattr(codec.message, "is_container", False) or not 0 < codec.length <= 8 or \
            any(s.multiplexer_ids or s.is_multiplexer or s.length < 1 for s in signals):
        return False
    bits = 8 * codec.length
    big = sorted((s for s in signals if s.byte_order == "big_endian"), key=lambda s: _network_bit(s.start))
    end, big_bits = 0, 0
    for s in big:  # create_big
        big_bits += max(0, _network_bit(s.start) - end) + s.length
        end = _network_bit(s.start) + s.length
    big_bits += max(0, bits - end)
    start, little_bits = bits, 0
    for s in reversed([s for s in signals if s.byte_order != "big_endian"]):  # create_little
        little_bits += max(0, start - (s.start + s.length)) + s.length
        start = s.start
    little_bits += max(0, start)
    return big_bits > bits or little_bits > bits


def _network_bit(start: int) -> int:
    """cantools' ``sawtooth_to_network_bitnum``: a big-endian start bit counted from the first byte's MSB."""
    return 8 * (start // 8) + (7 - start % 8)


def _signals(codec: MessageCodec) -> dict[str, _Signal]:
    return {spec.name: _Signal.of(spec, sig) for spec, sig in zip(codec.signals, codec.message.signals)}


SignalSpecTuple = tuple[bool, int, int, bool, int, Any, Any, str, str, dict[int, str]]
_INT64 = 1 << 63
_IDENTITY, _INTEGER, _FLOAT = 0, 1, 2  # what _tracecore computes: the raw value, int or float scaling


def _signal_spec(sig: _Signal, style: Style, first: bool) -> SignalSpecTuple | None:
    """One signal as :class:`canhil._tracecore.Formatter` takes it, or None if its integers do not fit the
    compiled arithmetic (128 bits): then the message is decoded through cantools.

    The texts are made here: ``, Name: `` and `` unit`` for text, ``,"Name":`` for JSON (no separator before the
    ``first`` signal), the labels by raw value (JSON strings in JSON), exactly as cantools formats a decoded
    value.
    """
    spec, scale, offset = sig.spec, sig.scale, sig.offset
    ints = [abs(x) for x in (scale, offset) if isinstance(x, int)]
    if any(x >= 1 << 62 for x in ints) or (isinstance(scale, int) and spec.length + abs(scale).bit_length() > 124):
        return None
    labels = sig.labels if style.choices else {}
    if any(not -_INT64 <= raw < _INT64 for raw in labels):
        return None
    kind = _IDENTITY if sig.identity else _INTEGER if isinstance(scale, int) and isinstance(offset, int) else _FLOAT
    unit = "" if style.json or sig.unit is None else " " + sig.unit
    texts = {raw: json.dumps(label) if style.json else label for raw, label in labels.items()}
    return (spec.big_endian, spec.shift, spec.length, spec.signed, kind, scale, offset, _prefix(sig, style, first),
            unit, texts)


_CHECKED, _HANDLED, _REFUSED = 0, 1, 2  # what _tracecore does with a frame of the message's length


def _message_spec(codec: MessageCodec, style: Style) -> tuple[Any, ...]:
    """One message as :class:`canhil._tracecore.Formatter` takes it: its kind (the compiled formatter writes
    its frames, or the error cantools gives every one of them, or they go through cantools); the texts around
    its payload and signals."""
    signals = [_signal_spec(sig, style, k == 0) for k, sig in enumerate(_signals(codec).values())] \
        if generated(codec) and codec.length <= 8 and (codec.data_id is None or codec.length > 1) else None
    kind = _HANDLED if signals is not None and None not in signals else _REFUSED if refused(codec) else _CHECKED
    crc_start = p1_crc(codec.data_id, b"") if codec.data_id is not None else -1
    if style.json:
        head = json.dumps({"id": codec.frame_id, "extended": codec.extended, "kind": "data"},
                          separators=JSON_SEPARATORS)[1:-1]
        opening, middle = f',{head},"data":"', '","message":' + json.dumps(codec.name) + ',"signals":{'
        if kind == _REFUSED:  # the rest of the checked path's record
            middle = middle[:-1] + 'null,"nonfinite":null,"error":' + json.dumps(REFUSED) + "}"
    else:
        opening, middle = (f"{codec.name}: {REFUSED}" if kind == _REFUSED else codec.name + "("), ""
    return (codec.frame_id, codec.extended, kind, codec.length, crc_start, opening, middle,
            signals if kind == _HANDLED else [])


class _Cantools(NamedTuple):
    """What the checked path needs of cantools besides its messages."""

    DecodeError: type[Exception]
    NamedSignalValue: type


@functools.cache
def _cantools() -> _Cantools:
    """cantools' names, imported on the first frame that needs them (a decode whose frames the compiled
    formatter writes imports no cantools: see :class:`Decoder`), once rather than per frame."""
    from cantools.database import DecodeError
    from cantools.database.namedsignalvalue import NamedSignalValue

    return _Cantools(DecodeError, NamedSignalValue)


def format_values(codec: MessageCodec, values: dict[str, Any]) -> str:
    """``Name(Sig: value unit, ...)`` from cantools' decoded values, as ``cantools decode`` prints them."""
    NamedSignalValue = _cantools().NamedSignalValue  # noqa: N806  (cantools' class)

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
    NamedSignalValue = _cantools().NamedSignalValue  # noqa: N806  (cantools' class)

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
    extended_as_standard: int = 0  # frames with 8-digit identifiers decoded as a standard message (as cantools)
    errors: Counter[str] = field(default_factory=Counter)  # "LCC_Command WRONG_CRC" → count
    other: Counter[str] = field(default_factory=Counter)  # remote / error / CAN FD frames

    def summary(self) -> str:
        parts = [f"{self.decoded} decoded", f"{self.unknown} with unknown id"]
        parts += [f"{n} {kind}" for kind, n in sorted(self.errors.items())]
        parts += [f"{n} {kind} frames" for kind, n in sorted(self.other.items())]
        return ", ".join(parts)


class Decoder:
    """Decode frames of one DBC in one :class:`Style`; keeps :attr:`counts`.

    ``db`` is the DBC's cantools ``Database`` or its :class:`~canhil.codec.network.Network`, which describes
    every message for the compiled formatter without importing cantools (cantools and the python-can it
    imports are most of a short decode's start-up). The frames that only cantools decodes (of a message the
    formatter does not handle, or with a bad CRC or an undefined multiplexer value) need cantools' own
    messages: with a network, ``database`` loads them when the first such frame comes. ``lenient`` decodes
    frames of a wrong length as far as they go (see the module's docstring).
    """

    def __init__(self, db: Database | Network, style: Style = TEXT,
                 database: Callable[[], Database] | None = None, *, lenient: bool = False) -> None:
        self.codecs: dict[tuple[int, bool], MessageCodec] = build_codecs(db)
        self.style = style
        self.lenient = lenient
        # cantools finds a message by the identifier's value alone: an extended frame no extended message
        # has is taken for the standard message of that value
        self._as_standard = {(can_id, True): c for (can_id, extended), c in self.codecs.items()
                             if not extended and (can_id, True) not in self.codecs}
        if isinstance(db, Network) and database is None:
            raise TypeError("a Decoder of a Network needs its database loader")
        self._database = database
        self._messages: dict[tuple[int, bool], Any] | None = None if isinstance(db, Network) else \
            {key: codec.message for key, codec in self.codecs.items()}
        # every message whose identifier candump can write: the compiled formatter leaves the frames of
        # messages it does not handle to the checked path, and writes those of unknown identifiers itself
        candump = [c for (can_id, extended), c in self.codecs.items()
                   if can_id <= (CAN_EFF_MASK if extended else CAN_SFF_MASK)]
        self._specs = [_message_spec(c, style) for c in candump]
        # the extended frames decoded as standard messages take the checked path, which counts them
        self._specs += [(can_id, True, _CHECKED, c.length, -1, "", "", [])
                        for (can_id, _), c in self._as_standard.items()]
        candump += self._as_standard.values()
        self._refused_errors = [f"{c.name} DECODE_ERROR" for c in candump]  # by spec: how refused frames count
        self._core = self._formatter()
        self.counts = DecodeCounts()

    def _formatter(self, channel: str | None = None) -> Formatter:
        return Formatter(self._specs, CRC8_TABLE, self.style.json, channel)

    def text(self, frame: LogFrame) -> str:
        """The part after ``" :: "`` for one frame (text style)."""
        if not (frame.remote or frame.error):
            out = self._core.body(frame.can_id, frame.extended, frame.data)
            if out is not None:
                self.counts.decoded += 1
                return out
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
        """The frame's message, counting error frames, unknown identifiers, remote frames and extended frames
        taken for standard messages."""
        codec = None if frame.error else self.codecs.get((frame.can_id, frame.extended))
        if codec is None and frame.extended and not frame.error:
            codec = self._as_standard.get((frame.can_id, True))
            self.counts.extended_as_standard += codec is not None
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
        if status is E2EStatus.WRONG_LENGTH and not self.lenient:
            self.counts.errors[f"{codec.name} WRONG_LENGTH"] += 1
            return f"length {len(data)}, expected {codec.length}", None
        message = self._message(codec)
        lenient = status is E2EStatus.WRONG_LENGTH  # and self.lenient: the signals it holds, as cantools does
        try:
            values = message.decode(data, decode_choices=self.style.choices, scaling=True, allow_truncated=lenient,
                                    allow_excess=lenient)
        except _cantools().DecodeError as exc:  # e.g. a multiplexer value the DBC does not define
            self.counts.errors[f"{codec.name} DECODE_ERROR"] += 1
            return str(exc), None
        if status is not None:
            self.counts.errors[f"{codec.name} {status.name}"] += 1
            return status.name, values
        self.counts.decoded += 1
        return None, values

    def _message(self, codec: MessageCodec) -> Any:
        """cantools' message of ``codec`` (from ``database`` on first need when the decoder has a network)."""
        if self._messages is None:
            assert self._database is not None
            self._messages = {(m.frame_id, bool(m.is_extended_frame)): m for m in self._database().messages}
        return self._messages[(codec.frame_id, codec.extended)]

    def decode_candump(self, reader: LogReader, channel: str | None = None,
                       encoding: str | None = None, errors: str = "strict") -> Iterator[Any]:
        """The output of ``canhil trace decode`` for a candump log, the hot loop: text as ``cantools decode
        --single-line`` prints it, or JSON lines as :meth:`json_line` writes them; as ``str``, or as bytes in
        ``encoding`` (with ``errors``) when one is given.

        Yields strings of many lines each (one write each): the compiled formatter's pieces of a chunk of the log
        (:mod:`canhil._tracecore`: the plain data frame lines of the messages it handles and of unknown
        identifiers), and between them the lines that went through the checked parser and :meth:`text` or
        :meth:`json_line`, which check everything and give the reasons. The compiled output is UTF-8 (ASCII unless
        the DBC's names are not): passed on as it is when that is already the encoding asked for.
        """
        core = self._core if channel is None else self._formatter(channel)
        checked = self._checked_line
        if encoding is None:
            compiled, own = operator.methodcaller("decode", "utf-8"), None
        else:
            same = codecs.lookup(encoding).name == "utf-8" or (core.ascii and _ascii_compatible(encoding))
            compiled = None if same else lambda b: b.decode("utf-8").encode(encoding, errors)
            own = operator.methodcaller("encode", encoding, errors)
        try:
            for first, text, _ in reader.text_chunks():
                split = None  # the chunk's lines, for the checked path
                lines: list[str] = []  # output of checked lines not yet given
                for item in core.chunk(text, first):
                    if item.__class__ is bytes:
                        if lines:
                            yield "".join(lines) if own is None else own("".join(lines))
                            lines.clear()
                        yield item if compiled is None else compiled(item)
                        continue
                    if split is None:
                        split = split_lines(text)
                    checked(reader, item, split[item - first], channel, lines.append)
                if lines:
                    yield "".join(lines) if own is None else own("".join(lines))
        finally:
            reader.report.frames += core.decoded + core.unknown
            self.counts.decoded += core.decoded
            self.counts.unknown += core.unknown
            core.decoded = core.unknown = 0
            for index, frames in core.take_refused():
                reader.report.frames += frames
                self.counts.errors[self._refused_errors[index]] += frames

    def _checked_line(self, reader: LogReader, number: int, line: str, channel: str | None,
                      append: Callable[[str], None]) -> None:
        """Parse one line with every check; append its output line if it is a frame on ``channel``.

        Counts the frame, or the bad line, in the reader.
        """
        parsed = reader.parse(number, line)
        if parsed is None:
            return
        reader.report.frames += 1
        if channel is not None and parsed.channel != channel:
            return
        append(self.output(line, parsed))

    def output(self, line: str, frame: LogFrame) -> str:
        """The output line of one frame read from ``line``."""
        if self.style.json:
            return self.json_line(frame)
        return f"{line.rstrip()} :: {self.text(frame)}\n"

    def json_line(self, frame: LogFrame) -> str:
        """One frame's JSON object and line end: ``signals`` as :func:`json_values` gives them, ``error`` the
        reason a frame of a known message was not decoded (or ``WRONG_CRC``, with its values).

        Written as ``json.dumps`` with :data:`JSON_SEPARATORS` writes the dict of these keys, but from a format
        string with each field encoded as that encoder encodes it: no dict and no encoder made per frame."""
        message = signals = nonfinite = error = None
        codec = self._codec(frame)
        if codec is not None:
            message = codec.name
            if not frame.remote:
                error, values = self._decode(codec, frame.data)
                if values is not None:
                    signals, nonfinite = json_values(values)
        t, channel, extended = frame.timestamp, frame.channel, frame.extended
        return _JSON_LINE % (
            frame.line, float.__repr__(t) if t.__class__ is float and math.isfinite(t) else _encode(_finite(t)),
            _string(channel) if channel.__class__ is str else _encode(channel), frame.can_id,
            "true" if extended is True else "false" if extended is False else _encode(extended), _kind(frame),
            frame.data.hex().upper(), "null" if message is None else _string(message),
            "null" if signals is None else _encode(signals), "null" if nonfinite is None else _encode(nonfinite),
            "null" if error is None else _string(error))


_JSON_LINE = ('{"line":%d,"timestamp":%s,"channel":%s,"id":%d,"extended":%s,"kind":"%s","data":"%s","message":%s,'
              '"signals":%s,"nonfinite":%s,"error":%s}\n')
_encode = json.JSONEncoder(separators=JSON_SEPARATORS).encode  # what json.dumps(..., separators=) makes per call
_string = json.encoder.encode_basestring_ascii  # how that encoder writes a str (ensure_ascii)


def _finite(t: Any) -> Any:
    """A timestamp for JSON: None for NaN and infinities, which JSON cannot hold."""
    return t if math.isfinite(t) else None


@functools.cache
def _ascii_compatible(encoding: str) -> bool:
    """Whether ``encoding`` writes ASCII text as its own bytes (then ASCII output needs no re-encoding)."""
    ascii_text = "".join(map(chr, range(128)))
    try:
        return ascii_text.encode(encoding) == ascii_text.encode("ascii")
    except (UnicodeError, LookupError):
        return False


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
