"""Per-message encoders/decoders compiled from a DBC, with E2E Profile 1 on the protected messages.

Why not cantools' ``Message.decode``: it is generic (bitstruct formats, choice and container handling, a
call chain per signal): ~2.2 µs for VDM_Sensors here, against ~0.7 µs for the straight-line form used here
(one ``int.from_bytes`` per byte order, then a shift, a mask and a multiply per signal). Traces of millions
of frames and ECUs that decode every frame they receive are what the difference is for.
:func:`_compile_decoder` writes that function once per message (the ``namedtuple`` / ``dataclasses``
technique); the tests check it against cantools. Messages with float or multiplexed signals keep cantools'
generic path.
"""

from __future__ import annotations

import enum
import functools
import math
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from canhil.cache import compiled_code
from canhil.codec import e2e
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.e2e import E2EReceiver, E2ESender, E2EStatus, PlainReceiver
from canhil.codec.roles import (
    REQUIRED_STATUS_VALUES,
    ROLES,
    UNITS,
    MapSection,
    MapSignal,
    RoleMap,
    load_map,
    unit_factor,
    unit_names,
)
from canhil.errors import E2EError, InputError, ParseError
from canhil.record import Record

if TYPE_CHECKING:
    import cantools.database

DATA_ID_ATTRIBUTE = "E2E_DataID"
CRC_SIGNAL = "Crc"
COUNTER_SIGNAL = "AliveCounter"



class CtrlStatus(enum.IntEnum):
    """Raw values of ``LCC_Command.CtrlStatus``; :meth:`Contract.from_database` checks the DBC agrees."""

    INIT = 0
    ACTIVE = 1
    SATURATED = 2
    FALLBACK = 3
    FAULT = 4

    @property
    def applied(self) -> bool:
        """The command was computed from sensor data and may steer the car (INIT/FALLBACK/FAULT may not)."""
        return self is CtrlStatus.ACTIVE or self is CtrlStatus.SATURATED

    @classmethod
    def of(cls, raw: float) -> CtrlStatus | None:
        """The status of a decoded raw value, or None for a value the contract does not name."""
        try:
            return cls(int(raw))
        except ValueError:
            return None

NS_PER_MS = 1_000_000


class SignalSpec(NamedTuple):
    """One signal reduced to what encode/decode need.

    ``shift`` is the position of the signal's least significant bit in the payload read as one integer:
    little-endian for Intel signals, big-endian for Motorola signals.
    """

    name: str
    big_endian: bool
    shift: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    choices: Mapping[int, str]  # raw value -> label

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def raw_bounds(self) -> tuple[int, int]:
        """Raw values allowed on encode: the bit width, narrowed to the DBC's physical range if it has one."""
        lo, hi = (-(1 << (self.length - 1)), (1 << (self.length - 1)) - 1) if self.signed else (0, self.mask)
        a = round((self.minimum - self.offset) / self.scale)
        b = round((self.maximum - self.offset) / self.scale)
        return max(lo, min(a, b)), min(hi, max(a, b))


def _spec(message_length: int, sig: Any) -> SignalSpec:
    big = sig.byte_order == "big_endian"
    if big:  # DBC Motorola start bit names the MSB in "sawtooth" numbering (byte*8 + bit, bit 7 = MSB)
        msb = (message_length - 1 - sig.start // 8) * 8 + sig.start % 8
        shift = msb - sig.length + 1
    else:
        shift = sig.start
    scale = sig.scale if sig.scale else 1
    lo_raw = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi_raw = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    span = sorted((lo_raw * scale + sig.offset, hi_raw * scale + sig.offset))
    minimum = sig.minimum if sig.minimum is not None else span[0]
    maximum = sig.maximum if sig.maximum is not None else span[1]
    return SignalSpec(sig.name, big, shift, sig.length, bool(sig.is_signed), scale, sig.offset,
                      minimum, maximum, sig.unit or "", dict(sig.choices or {}))


def raw_expression(s: SignalSpec, source: str | None = None, shift: int | None = None) -> str:
    """Python expression for the signal's raw value, given ``le``/``be``: the payload as one integer.

    ``source``/``shift`` read it from another integer instead (a field already cut out of the payload).
    """
    src = source or ("be" if s.big_endian else "le")
    shift = s.shift if shift is None else shift
    expr = f"({src} >> {shift} & {s.mask})" if shift else f"({src} & {s.mask})"
    if s.signed:
        half = 1 << (s.length - 1)
        expr = f"(({expr} ^ {half}) - {half})"  # two's complement sign extension without a branch
    return expr


def physical_expression(s: SignalSpec, raw: str) -> str:
    """Python expression for the physical value from the raw one: ``raw * scale + offset`` as cantools does."""
    expr = raw
    if s.scale != 1:
        expr = f"{expr} * {s.scale!r}"
    if s.offset:
        expr = f"{expr} + {s.offset!r}"
    return expr


def payload_prologue(specs: tuple[SignalSpec, ...]) -> list[str]:
    """Source lines that read ``data`` into the integers the expressions above use."""
    lines = ["    le = _from(data, 'little')"]
    if any(s.big_endian for s in specs):
        lines.append("    be = _from(data, 'big')")
    return lines


@functools.cache
def _crc_position_tables(length: int) -> tuple[list[int], ...]:
    """What each pair of payload bytes 1..length-1 adds to the E2E CRC, as tables indexed by the pair.

    The P1 CRC (no final XOR) is affine in the payload bits: ``crc(x) = crc(0) ^ g1(x1) ^ g2(x2) ^ ...``, where
    ``gi(b)`` is the CRC of a zero payload with byte i set to b and Data ID 0 (the Data ID only changes the
    constant ``crc(0)``). So the CRC of a whole payload is a few table lookups instead of a loop over its
    bytes; the tables are computed with :func:`e2e.p1_crc` itself and shared by all messages of one length.
    Being affine, ``gi`` is also known from its value at 0 and at the 8 single bits (every start builds
    these tables, and 8 CRCs per byte instead of 256 are most of that).
    """
    def single(i: int) -> list[int]:
        def crc_with(b: int) -> int:
            zeros = bytearray(length - 1)
            zeros[i - 1] = b
            return e2e.p1_crc(0, bytes(zeros))

        out = [crc_with(0)]
        for k in range(8):  # out[j + 2^k] = out[j] ^ (what bit k adds)
            bit = crc_with(1 << k) ^ out[0]
            out += [v ^ bit for v in out]
        return out

    tables = []
    for i in range(1, length, 2):
        lo = single(i)
        if i + 1 < length:
            # index = byte i + 256 * byte i+1: the row of byte i+1 = b is lo with every entry XORed with
            # hi[b], done on lo read as one 256-byte integer (a byte repeated 256 times has no carries)
            lo_int, ones = int.from_bytes(bytes(lo), "little"), int.from_bytes(bytes([1]) * 256, "little")
            rows = b"".join((lo_int ^ ones * h).to_bytes(256, "little") for h in single(i + 1))
            tables.append(list(rows))  # a list: indexing one is the faster lookup in the decoders
        else:
            tables.append(lo)
    return tuple(tables)


def crc_mismatch(data_id: int, length: int, namespace: dict[str, Any]) -> str:
    """Python expression, true when byte 0 of ``data`` is not the E2E CRC of the rest (``len(data) == length``).

    One ``struct`` call cuts the payload into the CRC byte and the pairs of bytes the tables are indexed by
    (cheaper than shifting the payload as one big integer). Adds what it uses to ``namespace``.
    """
    tables = _crc_position_tables(length)
    pairs = "H" * ((length - 1) // 2) + ("B" if (length - 1) % 2 else "")
    namespace["_crc_words"] = struct.Struct("<B" + pairs).unpack
    terms = [f"{e2e.p1_crc(data_id, bytes(length - 1))}"]
    for k, table in enumerate(tables):
        namespace[f"_crc{k}"] = table
        terms.append(f"_crc{k}[w[{k + 1}]]")
    return "(w := _crc_words(data))[0] != " + " ^ ".join(terms)


def compile_function(source: list[str], name: str, namespace: dict[str, Any]) -> Any:
    """Compile generated source (our own, from a DBC's numbers and names only) and return function ``name``."""
    namespace = {"_from": int.from_bytes, **namespace}
    exec(compiled_code("\n".join(source), f"<canhil {name}>"), namespace)  # noqa: S102 - own source
    return namespace[name]


def _compile_decoder(specs: tuple[SignalSpec, ...], length: int, data_id: int | None,
                     refuse: Callable[[bytes, bool], Any], constants: Mapping[str, Any] | None = None,
                     tables: Mapping[str, Mapping[int, int]] | None = None):
    """Straight-line ``decode(data, *, check=True) -> dict[str, int | float]`` for one message.

    A payload of the wrong length, or (with ``check``) with a bad E2E CRC, goes to ``refuse(data, check)``,
    which raises the error that says why. ``constants`` and ``tables``: see :class:`MessageCodec`.
    """
    namespace: dict[str, Any] = {"_refuse": refuse}
    tables = tables or {}
    items = []
    for k, s in enumerate(specs):
        if s.name in tables:
            namespace[f"_table{k}"] = tables[s.name]
            items.append(f"{s.name!r}: _table{k}.get({raw_expression(s)}, -1)")
        else:
            items.append(f"{s.name!r}: {physical_expression(s, raw_expression(s))}")
    for k, (name, value) in enumerate((constants or {}).items()):
        namespace[f"_const{k}"] = value
        items.append(f"{name!r}: _const{k}")
    source = ["def decode(data, *, check=True):", f"    if len(data) != {length}:", "        _refuse(data, check)",
              *payload_prologue(specs)]
    if data_id is not None:
        source += [f"    if check and {crc_mismatch(data_id, length, namespace)}:",
                   "        _refuse(data, check)"]
    source.append("    return {" + ", ".join(items) + "}")
    return compile_function(source, "decode", namespace)


class MessageCodec:
    """Encode and decode one message; E2E-protected when the DBC gives it an ``E2E_DataID``.

    Stateless, like cantools' ``Message``: the alive counter of a sent stream is the sender's
    (:meth:`sender`), the receive state the receiver's (:meth:`receiver`), so one codec serves every ECU.
    Encoding checks every value against the signal's range and raises :class:`InputError` naming the signal,
    unless ``clamp=True``: then values are saturated. An ECU should clamp only values it knows may exceed the
    range, never to hide a bug.
    """

    def __init__(self, message: Any, data_id: int | None = None, *,
                 roles: Mapping[str, tuple[str, float, str, str]] | None = None,
                 constants: Mapping[str, Any] | None = None,
                 tables: Mapping[str, tuple[Mapping[int, int], Mapping[int, int]]] | None = None,
                 unprotected: bool = False) -> None:
        """``unprotected``: the network says the message carries no E2E protection (a map's ``e2e = "none"``):
        its :meth:`receiver` checks lengths and timeouts only, its :meth:`sender` keeps no counter that matters.
        ``roles`` (from a network map, :meth:`Contract.from_map`): the signals that play a part in the loop, by
        DBC name: (canhil's name for it, the factor from its unit to SI, the SI unit, its own unit); :attr:`origin`
        keeps (DBC name, factor, own unit) by canhil's name. The codec then decodes and
        encodes only those, under canhil's names in SI units; the message's other signals are sent at the raw
        value nearest 0 in their range. ``constants``: more decoded values, for the roles the message lacks.
        ``tables``: (value of each raw value, raw value of each value), by canhil's signal name: a status the DBC
        numbers its own way; a raw value the table lacks decodes as -1."""
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.extended: bool = bool(message.is_extended_frame)
        self.length: int = message.length
        self.data_id = data_id
        self.unprotected = unprotected and data_id is None
        self.cycle_time_ms: int | None = message.cycle_time
        specs = tuple(_spec(self.length, s) for s in message.signals)
        self.origin: dict[str, tuple[str, float, str]] = {}  # canhil's name -> the DBC's name, factor, unit
        fixed: tuple[SignalSpec, ...] = ()
        if roles is not None:
            fixed = tuple(spec for spec in specs if spec.name not in roles)
            specs = tuple(_in_unit(spec, *roles[spec.name][:3]) for spec in specs if spec.name in roles)
            self.origin = {canonical: (name, factor, unit) for name, (canonical, factor, _, unit) in roles.items()}
        self.signals: tuple[SignalSpec, ...] = specs
        self.fixed = fixed  # signals that play no part: sent at their raw value nearest 0
        self._fixed_le = self._fixed_be = 0
        for spec in fixed:
            lo, hi = spec.raw_bounds()
            bits = (min(max(round(-spec.offset / spec.scale), lo), hi) & spec.mask) << spec.shift
            if spec.big_endian:
                self._fixed_be |= bits
            else:
                self._fixed_le |= bits
        self.constants: dict[str, Any] = dict(constants or {})
        self.decode_tables = {name: dict(decode) for name, (decode, _) in (tables or {}).items()}
        self.encode_tables = {name: dict(encode) for name, (_, encode) in (tables or {}).items()}
        self.by_name: dict[str, SignalSpec] = {s.name: s for s in self.signals}
        self.fast = not any(s.is_float or s.multiplexer_ids or s.is_multiplexer for s in message.signals)
        e2e_names = (CRC_SIGNAL, COUNTER_SIGNAL) if data_id is not None else ()
        self._encoded = tuple((s, *s.raw_bounds()) for s in self.signals if s.name not in e2e_names)
        self._encoder: Callable[[Mapping[str, float], int | None, bool], bytes] | None = None  # on first use
        self.crc_ok: Callable[[bytes], bool] | None = e2e.crc_checker(data_id) if data_id is not None else None
        if data_id is not None:
            self._check_e2e_layout()

    @classmethod
    def from_message(cls, message: Any) -> MessageCodec:
        data_id = message.dbc.attributes.get(DATA_ID_ATTRIBUTE) if message.dbc is not None else None
        return cls(message, None if data_id is None else int(data_id.value))

    def __repr__(self) -> str:
        return f"MessageCodec({self.name}, 0x{self.frame_id:X}, length={self.length}, data_id={self.data_id})"

    # -- receive --------------------------------------------------------------------------------------------
    @functools.cached_property
    def decoder(self) -> Callable[..., dict[str, float]]:
        """What :meth:`decode` calls: the generated function where the message allows it, else cantools'
        generic path. Hot loops (trace decoding) may bind it directly and save the method call. Generated on
        first use: compiling it for every message of a DBC was most of building the codecs, which a command
        that decodes only some of them (``canhil trace decode``) pays at each start."""
        if not self.fast:
            return self._generic_decode
        return _compile_decoder(self.signals, self.length, self.data_id if self.length > 1 else None, self._refuse,
                                self.constants, self.decode_tables)

    def dbc_name(self, name: str) -> str:
        """The DBC's name of the signal canhil calls ``name`` (the same on the packaged network)."""
        return self.origin.get(name, (name,))[0]

    def verify(self, data: bytes) -> E2EStatus | None:
        """``WRONG_LENGTH`` or ``WRONG_CRC`` if the payload fails the codec's checks, else None."""
        if len(data) != self.length:
            return E2EStatus.WRONG_LENGTH
        if self.crc_ok is not None and not self.crc_ok(data):
            return E2EStatus.WRONG_CRC
        return None

    def decode(self, data: bytes, *, check: bool = True) -> dict[str, float]:
        """Physical values of every signal (raw integers where the DBC has no scaling), incl. AliveCounter.

        Wrong length always raises :class:`E2EError`; a bad CRC raises too unless ``check=False``. The error's
        ``kind`` attribute is ``"WRONG_LENGTH"`` or ``"WRONG_CRC"`` (the :class:`E2EStatus` name).
        """
        return self.decoder(data, check=check)

    def _generic_decode(self, data: bytes, *, check: bool = True) -> dict[str, float]:
        """cantools' path, for float and multiplexed signals; the same checks as the generated decoders."""
        if len(data) != self.length or (check and self.crc_ok is not None and not self.crc_ok(data)):
            self._refuse(data, check)
        return self.message.decode(data, decode_choices=False, scaling=True, allow_truncated=False)

    def _refuse(self, data: bytes, check: bool) -> None:
        """Raise the error for a payload :meth:`decode` refuses (wrong length, or a bad CRC when checked)."""
        if len(data) != self.length:
            message = f"{self.name}: length {len(data)}, expected {self.length}"
            raise _e2e_error(message, E2EStatus.WRONG_LENGTH)
        expected = e2e.p1_crc(self.data_id, data[1:]) if self.data_id is not None else 0
        message = f"{self.name}: CRC 0x{data[0]:02X}, expected 0x{expected:02X}"
        raise _e2e_error(message, E2EStatus.WRONG_CRC)

    def sender(self) -> E2ESender:
        """An :class:`E2ESender` (the alive counter) for one stream of this message (of an unprotected one: a
        counter that goes nowhere)."""
        if self.data_id is None and not self.unprotected:
            raise InputError(f"{self.name} is not E2E protected (no {DATA_ID_ATTRIBUTE} in the DBC)")
        return E2ESender(self.data_id)

    def receiver(self, *, timeout_ns: int | None = None, **options: Any) -> E2EReceiver | PlainReceiver:
        """An :class:`E2EReceiver` for this message (a :class:`PlainReceiver` for an unprotected one); the
        timeout defaults to 3 cycle times."""
        if self.data_id is None and not self.unprotected:
            raise InputError(f"{self.name} is not E2E protected (no {DATA_ID_ATTRIBUTE} in the DBC)")
        if timeout_ns is None:
            timeout_ns = 3 * (self.cycle_time_ms or 100) * NS_PER_MS
        if self.data_id is None:
            return PlainReceiver(length=self.length, timeout_ns=timeout_ns)
        return E2EReceiver(self.data_id, length=self.length, timeout_ns=timeout_ns, **options)

    # -- send -----------------------------------------------------------------------------------------------
    def encode(self, values: Mapping[str, float], *, counter: int | None = None,
               clamp: bool = False) -> bytes:
        """Payload from physical values. E2E messages need ``counter`` (from their :class:`E2ESender`, or any
        0..15 for fault injection) and get ``AliveCounter`` and ``Crc`` filled in here; values given for those
        two signals are ignored.

        Runs a function generated for the message on first use (:func:`_compile_encoder`): the ECUs encode
        every frame they send, and the loop over the signals was a tenth of a virtual-time run.
        """
        encoder = self._encoder
        if encoder is None:
            encoder = self._encoder = _compile_encoder(self) if self.fast else self._encode_checked
        return encoder(values, counter, clamp)

    def _encode_checked(self, values: Mapping[str, float], counter: int | None, clamp: bool) -> bytes:
        """:meth:`encode` as a loop over the signals, with every check and its error: the generated encoder
        gives its input here when anything is wrong with it, so the errors are written once."""
        if self.data_id is not None and counter is None:
            raise InputError(f"{self.name} is E2E protected: encode needs its alive counter (see sender())")
        le, be = self._fixed_le, self._fixed_be
        for spec, lo, hi in self._encoded:
            try:
                value = values[spec.name]
            except KeyError:
                raise InputError(f"{self.name}: no value for signal '{spec.name}'") from None
            table = self.encode_tables.get(spec.name)
            raw = _raw(self.name, spec, value) if table is None else _raw_of(self.name, spec, value, table)
            if not lo <= raw <= hi:
                if not clamp:
                    raise InputError(f"{self.name}.{spec.name} = {float(value)!r} {spec.unit}".rstrip()
                                     + f" is outside [{spec.minimum:g}, {spec.maximum:g}]")
                raw = min(max(raw, lo), hi)
            bits = (raw & spec.mask) << spec.shift
            if spec.big_endian:
                be |= bits
            else:
                le |= bits
        if be:
            le |= int.from_bytes(be.to_bytes(self.length, "big"), "little")
        payload = bytearray(le.to_bytes(self.length, "little"))
        if self.data_id is not None:
            e2e.protect(self.data_id, payload, counter)
        return bytes(payload)

    def _check_e2e_layout(self) -> None:
        crc, ctr = self.by_name.get(CRC_SIGNAL), self.by_name.get(COUNTER_SIGNAL)
        if crc is None or ctr is None:
            missing = CRC_SIGNAL if crc is None else COUNTER_SIGNAL
            raise ParseError(f"E2E message '{self.name}' lacks signal '{missing}'")
        if (crc.big_endian, crc.shift, crc.length) != (False, 0, 8) or \
                (ctr.big_endian, ctr.shift, ctr.length) != (False, 8, 4):
            raise ParseError(f"E2E message '{self.name}': '{CRC_SIGNAL}' must be byte 0 and "
                             f"'{COUNTER_SIGNAL}' the low nibble of byte 1 (E2E Profile 1 layout)")


def _compile_encoder(codec: MessageCodec) -> Callable[[Mapping[str, float], int | None, bool], bytes]:
    """Straight-line ``encode(values, counter, clamp)`` for one message: the same arithmetic as
    :meth:`MessageCodec._encode_checked`, signal by signal, and that method for any input it would refuse."""
    namespace: dict[str, Any] = {"_slow": codec._encode_checked, "_float": float, "_isfinite": math.isfinite,
                                 "_protect": e2e.protect}
    slow = "        return _slow(values, counter, clamp)"
    source = ["def encode(values, counter, clamp):"]
    if codec.data_id is not None:
        source += ["    if counter is None:", slow]
    if codec._encoded:
        source.append("    try:")
        source += [f"        n{k} = _float(values[{spec.name!r}])" for k, (spec, _, _) in enumerate(codec._encoded)]
        source += ["    except (KeyError, TypeError, ValueError):", slow]
        finite = " and ".join(f"_isfinite(n{k})" for k in range(len(codec._encoded)))
        source += [f"    if not ({finite}):", slow]
    parts: dict[bool, list[str]] = {False: [], True: []}
    for k, (spec, lo, hi) in enumerate(codec._encoded):
        table = codec.encode_tables.get(spec.name)
        if table is not None:  # a value the network numbers its own way: its raw value, or the checked path
            namespace[f"_table{k}"] = table
            source += [f"    r{k} = _table{k}.get(n{k})", f"    if r{k} is None:", slow]
        else:
            source += [f"    r{k} = (n{k} - {spec.offset!r}) / {spec.scale!r}",
                       f"    if not _isfinite(r{k}):", slow,
                       f"    r{k} = round(r{k})"]
        source += [f"    if not {lo} <= r{k} <= {hi}:",
                   "        if not clamp:", "    " + slow,
                   f"        r{k} = min(max(r{k}, {lo}), {hi})"]
        parts[spec.big_endian].append(f"(r{k} & {spec.mask}) << {spec.shift}")
    for big, bits in ((False, codec._fixed_le), (True, codec._fixed_be)):
        if bits:
            parts[big].append(str(bits))
    source.append(f"    le = {' | '.join(parts[False]) or '0'}")
    if parts[True]:
        source += [f"    be = {' | '.join(parts[True])}", "    if be:",
                   f"        le |= _from(be.to_bytes({codec.length}, 'big'), 'little')"]
    source.append(f"    payload = bytearray(le.to_bytes({codec.length}, 'little'))")
    if codec.data_id is not None:
        source.append(f"    _protect({codec.data_id}, payload, counter)")
    source.append("    return bytes(payload)")
    return compile_function(source, "encode", namespace)


def _e2e_error(message: str, status: E2EStatus) -> E2EError:
    error = E2EError(message)
    error.kind = status.name  # type: ignore[attr-defined] - lets receivers count failures by kind
    return error


def _raw(message: str, spec: SignalSpec, value: float) -> int:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{message}.{spec.name}: value {value!r} is not a number") from None
    if not math.isfinite(number):
        raise InputError(f"{message}.{spec.name}: value {number!r} is not finite")
    scaled = (number - spec.offset) / spec.scale
    if not math.isfinite(scaled):  # a finite value beyond float range once scaled: outside any signal's range
        return _BEYOND if scaled > 0 else -_BEYOND
    return round(scaled)


_BEYOND = 1 << 128  # a raw value outside every signal's range (raw values have at most 64 bits)


def _raw_of(message: str, spec: SignalSpec, value: float, table: Mapping[float, int]) -> int:
    """The raw value a table gives ``value`` (a status the network numbers its own way)."""
    raw = table.get(value)
    if raw is None:
        raise InputError(f"{message}.{spec.name}: value {value!r} has no raw value on this network "
                         f"(it has {', '.join(str(v) for v in sorted(table))})")
    return raw


def _in_unit(spec: SignalSpec, name: str, factor: float, unit: str) -> SignalSpec:
    """``spec`` under canhil's ``name``, its physical values multiplied by ``factor`` (to SI ``unit``)."""
    if factor == 1.0:
        return spec._replace(name=name, unit=unit)
    low, high = sorted((spec.minimum * factor, spec.maximum * factor))
    return spec._replace(name=name, scale=spec.scale * factor, offset=spec.offset * factor, minimum=low,
                         maximum=high, unit=unit)


def build_codecs(db: cantools.database.Database) -> dict[tuple[int, bool], MessageCodec]:
    """Every message of ``db`` keyed by ``(frame_id, extended)``."""
    return {(m.frame_id, bool(m.is_extended_frame)): MessageCodec.from_message(m) for m in db.messages}


def sample_time_ms(t_ns: int, wrap_ms: int = 256) -> int:
    """The ``SampleTime`` field for sampling instant ``t_ns``: whole milliseconds modulo the wrap."""
    return (t_ns // NS_PER_MS) % wrap_ms


class Contract(Record):
    """The control messages of a network, checked against its DBC when loaded: their codecs present the loop's
    roles under canhil's signal names (``YawRate``, ``FyfDemand`` ...) in SI units, whatever the DBC calls them
    (:mod:`canhil.codec.roles`).

    ``chassis`` is None when the network has no chassis message. ``sample_time_wrap_ms`` is where
    ``SampleTime`` wraps (256 ms for 8 bits at 1 ms), taken from the DBC (256 when the network sends no sample
    time). ``roles`` is the map the contract was built from.
    """

    __slots__ = _fields = ("sensors", "chassis", "command", "sample_time_wrap_ms", "roles")
    _not_compared = ("roles",)  # (where it came from: not part of what it is, nor of its repr)
    sensors: MessageCodec
    chassis: MessageCodec | None
    command: MessageCodec
    sample_time_wrap_ms: int
    roles: RoleMap

    def __init__(self, sensors: MessageCodec, chassis: MessageCodec | None, command: MessageCodec,
                 sample_time_wrap_ms: int, roles: RoleMap) -> None:
        self._assign(locals())

    @classmethod
    def from_database(cls, db: cantools.database.Database, path: object = None) -> Contract:
        """The packaged network's roles (its map, ``canhil.toml``) on ``db`` (a cantools ``Database`` or the
        :class:`canhil.codec.network.Network` that mirrors one), loaded from ``path``."""
        return cls.from_map(db, load_map(dbc=Path(str(path)) if path is not None else None))

    @classmethod
    def from_map(cls, db: cantools.database.Database, roles: RoleMap) -> Contract:
        """The contract of a network map on ``db`` (the map's DBC, loaded). Every problem is an error naming the
        map's key (see :meth:`RoleMap.error`), before anything runs."""
        named: dict[str, str] = {}
        for section in roles.sections:
            other = named.setdefault(section.message, section.name)
            if other != section.name:
                raise roles.error(f"{section.name}.message", f"message '{section.message}' is the {other} message "
                                                             "already")
        codecs = {section.name: _role_codec(db, roles, section) for section in roles.sections}
        seen: dict[tuple[int, bool], str] = {}
        for section, codec in codecs.items():
            other = seen.setdefault((codec.frame_id, codec.extended), section)
            if other != section:
                raise roles.error(f"{section}.message", f"message '{codec.name}' has the identifier of the {other} "
                                                        f"message (0x{codec.frame_id:X})")
        ids = [c.data_id for c in codecs.values() if c.data_id is not None]
        if len(set(ids)) != len(ids):
            raise roles.error("sensors.data_id", f"the control messages need distinct {DATA_ID_ATTRIBUTE} values, "
                                                 f"got {ids}")
        sample = codecs["sensors"].by_name.get(SAMPLE_TIME)
        echo = codecs["command"].by_name.get(ECHO)
        if sample is not None and sample.signed:
            raise roles.error("sensors.sample_time", f"'{codecs['sensors'].dbc_name(SAMPLE_TIME)}' must be "
                                                     "unsigned (it counts milliseconds modulo its wrap)")
        if echo is not None and (sample.length, sample.scale, sample.offset, sample.signed) != \
                (echo.length, echo.scale, echo.offset, echo.signed):
            raise roles.error("command.echo", f"'{codecs['command'].dbc_name(ECHO)}' must be encoded like "
                                              f"'{codecs['sensors'].dbc_name(SAMPLE_TIME)}' "
                                              "(unsigned, same width and scale)")
        wrap = round((1 << sample.length) * sample.scale) if sample is not None else DEFAULT_WRAP_MS
        return cls(codecs["sensors"], codecs.get("chassis"), codecs["command"], wrap, roles)

    @classmethod
    def load(cls, path: object = None) -> Contract:
        """Load a DBC (default: the packaged one) and check the packaged map's contract on it."""
        path = path if path is not None else default_dbc_path()
        return cls.from_database(load_database(path), path=path)

    @property
    def codecs(self) -> tuple[MessageCodec, ...]:
        """The control messages the network has: sensors, chassis (if any), command."""
        return tuple(c for c in (self.sensors, self.chassis, self.command) if c is not None)

    @property
    def names(self) -> tuple[str, ...]:
        """The control messages' names (the ECUs send them; a restbus leaves them out)."""
        return tuple(c.name for c in self.codecs)

    @property
    def echo(self) -> bool:
        """Does the command echo the sample time of the sensor frame it was computed from?"""
        return ECHO in self.command.by_name

    @property
    def status(self) -> bool:
        """Does the command say the controller's state? (Without, every valid command is applied.)"""
        return STATUS in self.command.by_name

    def by_id(self, frame_id: int, extended: bool) -> MessageCodec | None:
        for codec in (self.sensors, self.chassis, self.command):
            if codec is not None and codec.frame_id == frame_id and codec.extended == extended:
                return codec
        return None


SAMPLE_TIME, ECHO, STATUS = "SampleTime", "EchoSampleTime", "CtrlStatus"
DEFAULT_WRAP_MS = 256  # the sample-time wrap of a network that sends no sample time (nothing depends on it)
# What a decoded message gives for a role the network lacks: no value (None), but a sample time of 0 (a
# controller echoes it, into a command that has no echo) and, without a status, ACTIVE (every valid command is
# applied: a controller without valid data sends none).
_MISSING = {SAMPLE_TIME: 0, STATUS: 1}


def _role_codec(db: Any, roles: RoleMap, section: MapSection) -> MessageCodec:
    """The codec of one control message of a map: see :meth:`Contract.from_map`."""
    name = section.message
    try:
        message = db.get_message_by_name(name)
    except KeyError:
        raise roles.error(f"{section.name}.message", f"lacks message '{name}'", dbc=True) from None
    have = {s.name: s for s in message.signals}
    attribute = message.dbc.attributes.get(DATA_ID_ATTRIBUTE) if message.dbc is not None else None
    e2e_profile = section.e2e or ("P01" if attribute is not None or section.data_id is not None else "none")
    data_id = None
    if e2e_profile == "P01":
        data_id = section.data_id if section.data_id is not None else \
            (int(attribute.value) if attribute is not None else None)
        if data_id is None:
            hint = "" if roles.packaged else ": give its data_id, or e2e = \"none\""
            raise roles.error(f"{section.name}.e2e", f"message '{name}' has no {DATA_ID_ATTRIBUTE} attribute{hint}")
    mapping: dict[str, tuple[str, float, str, str]] = {}  # DBC signal -> canhil's name, factor, SI and own unit
    played: dict[str, str] = {}  # DBC signal -> the map's key of its role

    def signal_of(key: str, signal: str) -> Any:
        """The DBC's signal of a role: there, and playing no other role."""
        if signal not in have:
            raise roles.error(key, f"message '{name}' lacks signal '{signal}'", dbc=True)
        if signal in played:
            raise roles.error(key, f"signal '{signal}' plays {played[signal]} already")
        played[signal] = key
        return have[signal]

    if data_id is not None:
        for key, signal, canonical in (("crc", section.crc, CRC_SIGNAL), ("counter", section.counter, COUNTER_SIGNAL)):
            signal_of(f"{section.name}.{key}", signal)
            mapping[signal] = (canonical, 1.0, "", "")
    tables: dict[str, tuple[dict[int, int], dict[int, int]]] = {}
    for ms in section.signals:
        sig = signal_of(ms.key, ms.signal)
        quantity = ms.role.quantity
        si_unit = UNITS[quantity][0]
        unit = ms.unit if ms.unit is not None else (sig.unit or "")
        if quantity == "status":
            factor = 1.0
            table = _status_table(roles, ms, sig, _spec(message.length, sig), section.status_values)
            if table is not None:
                tables[ms.role.signal] = table
        else:
            if not unit.strip():
                raise roles.error(ms.key, f"signal '{ms.signal}' has no unit in the DBC: give it in the map, "
                                          f"{ms.role.key} = {{ signal = \"{ms.signal}\", unit = \"{si_unit}\" }}")
            factor = unit_factor(quantity, unit)
            if factor is None:
                raise roles.error(ms.key, f"signal '{ms.signal}' has unit '{unit}', not one of the "
                                          f"{ms.role.what}'s ({unit_names(quantity)}); give its unit in the map")
        mapping[ms.signal] = (ms.role.signal, factor, si_unit, unit)
    present = {ms.role.key for ms in section.signals}
    constants = {r.signal: _MISSING.get(r.signal) for r in ROLES if r.section == section.name and r.key not in present}
    if all(canonical == dbc and factor == 1.0 for dbc, (canonical, factor, _, _) in mapping.items()) \
            and set(mapping) == set(have) and not constants and not tables:
        codec = MessageCodec(message, data_id, unprotected=data_id is None)  # the DBC as it is, by its own names
    else:
        if any(s.is_float or s.multiplexer_ids or s.is_multiplexer for s in message.signals):
            raise roles.error(f"{section.name}.message", f"message '{name}' has float or multiplexed signals: "
                                                         "a mapped control message cannot (give it integer signals)")
        codec = MessageCodec(message, data_id, roles=mapping, constants=constants, tables=tables,
                             unprotected=data_id is None)
    if section.period_ms is not None:
        codec.cycle_time_ms = section.period_ms
    return codec


def _status_table(roles: RoleMap, ms: MapSignal, signal: Any, spec: SignalSpec,
                  values: tuple[tuple[str, int], ...] | None) -> tuple[dict[int, int], dict[int, int]] | None:
    """(raw -> CtrlStatus value, CtrlStatus value -> raw) of a status signal, None when its raw values are
    canhil's own. The raw values come from the map, else from the DBC's value table (labels ACTIVE, SATURATED,
    FALLBACK and, if it has them, INIT and FAULT); a state the network does not name (INIT, FAULT) is sent as
    FALLBACK: the vehicle applies none of the three."""
    if values is None:
        labels = {str(label).upper(): int(raw) for raw, label in (signal.choices or {}).items()}
        values = tuple((member.name, labels[member.name]) for member in CtrlStatus if member.name in labels)
        missing = [n.upper() for n in REQUIRED_STATUS_VALUES if n.upper() not in labels]
        if missing:
            raise roles.error(ms.key, f"signal '{ms.signal}' has no value table naming {', '.join(missing)}: give "
                                      f"the raw values in the map, status = {{ signal = \"{ms.signal}\", active = "
                                      "1, saturated = 2, fallback = 3 }")
    lo, hi = spec.raw_bounds()
    for state, raw in values:
        if not lo <= raw <= hi:
            raise roles.error(ms.key, f"{state} = {raw} is outside the raw range {lo}..{hi} of '{ms.signal}'")
    decode = {raw: CtrlStatus[state].value for state, raw in values}
    if all(raw == value for raw, value in decode.items()) and len(decode) == len(CtrlStatus):
        return None
    named = dict(values)
    encode = {member.value: named.get(member.name, named["FALLBACK"]) for member in CtrlStatus}
    return decode, encode
