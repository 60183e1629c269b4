"""CAN FD frames (ISO 11898-1:2015) and their length on the wire, in each of the two bit-rate phases.

Format (11-bit / 29-bit identifier)::

    SOF | ID 11 | RRS | IDE | FDF | res | BRS || ESI | DLC 4 | data 8n || SC 4 | CRC 17/21 || CRC del | ...
    SOF | ID 11 | SRR | IDE | ID 18 | RRS | FDF | res | BRS || ESI | ...
    ... CRC del | ACK slot | ACK del | EOF 7 | IFS 3

- Dynamic stuffing (a complementary bit after five equal bits) runs from SOF to the end of the data field. A
  stuff condition at the last data bit adds no dynamic stuff bit: the fixed stuff bit that follows serves.
- SC is the stuff count: the number of dynamic stuff bits modulo 8, Gray-coded (3 bits), and an even-parity bit.
- CRC-17 (up to 16 data bytes) or CRC-21 (more), register starting at 1 followed by zeros, over the stuffed
  bits SOF..data (dynamic stuff bits included) and SC.
- Fixed stuff bits in the CRC field: one before SC, then one after every 4th bit of SC ‖ CRC, each the
  complement of the bit before it (6 with CRC-17, 7 with CRC-21); no dynamic stuffing there.
- With BRS set the data phase runs at the data bit rate. This module counts ESI through the last CRC bit
  (stuff bits after BRS included) in the data phase and SOF..BRS and CRC delimiter..IFS in the arbitration
  phase; the switch inside BRS and the CRC delimiter at their sample points is not split.

Lengths include the 3-bit intermission, like :mod:`canhil.bus.frame`. No library counts bits on the wire, so
this is written here: :func:`wire_bits` builds the frame a bit at a time and is what everything else counts.
"""

from __future__ import annotations

import re
from fractions import Fraction
from functools import lru_cache
from typing import ClassVar

from canhil.bus.frame import EFF_MASK, INTERMISSION_BITS, SFF_MASK, arbitration_key, check_identifier
from canhil.bus.units import BitTime, bit_time
from canhil.errors import InputError
from canhil.record import Frozen

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)  # data bytes per DLC 0..15
DEFAULT_DATA_BITRATE = 2_000_000  # the data phase most CAN FD buses run (with 500 kbit/s arbitration)
CRC17_POLY = 0x1685B  # x^17 + x^16 + x^14 + x^13 + x^11 + x^6 + x^4 + x^3 + x + 1 without x^17
CRC21_POLY = 0x102899  # x^21 + x^20 + x^13 + x^11 + x^7 + x^4 + x^3 + 1 without x^21
GRAY = (0b000, 0b001, 0b011, 0b010, 0b110, 0b111, 0b101, 0b100)
ARBITRATION_BITS = {False: 17, True: 36}  # SOF .. BRS
CONTROL_DATA_BITS = 5  # ESI and DLC, before the data bytes
TAIL_BITS = 1 + 1 + 1 + 7 + INTERMISSION_BITS  # CRC delimiter, ACK slot, ACK delimiter, EOF, intermission


class FdFrame(Frozen):
    """A CAN FD data frame (FD frames have no remote form). ``esi`` set: the sender is error-passive."""

    __slots__ = _fields = ("can_id", "data", "extended", "brs", "esi")
    can_id: int
    data: bytes
    extended: bool
    brs: bool
    esi: bool
    remote: ClassVar[bool] = False
    fd: ClassVar[bool] = True

    def __init__(self, can_id: int, data: bytes = b"", extended: bool = False, brs: bool = True,
                 esi: bool = False) -> None:
        if not isinstance(data, bytes):
            data = bytes(data)
        check_identifier(can_id, extended)
        if len(data) not in FD_LENGTHS:
            raise InputError(f"a CAN FD frame carries {', '.join(map(str, FD_LENGTHS))} data bytes, got {len(data)}")
        self._assign(locals())

    @property
    def dlc(self) -> int:
        return FD_LENGTHS.index(len(self.data))

    @classmethod
    def parse(cls, text: str) -> FdFrame:
        """Read candump CAN FD syntax: ``123##1DEADBEEF`` (flags nibble: 1 = BRS, 2 = ESI; ``.`` separators)."""
        m = _CANDUMP_FD_RE.fullmatch(text.strip())
        if m is None:
            raise InputError(f"{text!r} is not a CAN FD frame in candump syntax (e.g. 123##1DEADBEEF)")
        ident, extended = int(m["id"], 16), len(m["id"]) == 8
        if (ident > EFF_MASK) if extended else (ident > SFF_MASK):
            raise InputError(f"{text!r}: identifier 0x{ident:X} is out of range")
        flags = int(m["flags"], 16)
        if flags > 3:
            raise InputError(f"{text!r}: flags nibble {flags:X} is not 0..3 (1 = BRS, 2 = ESI)")
        return cls(ident, bytes.fromhex(m["data"].replace(".", "")), extended, bool(flags & 1), bool(flags & 2))

    @property
    def arbitration_key(self) -> int:
        """As a classical data frame's: RRS sits where RTR does and is dominant."""
        return arbitration_key(self.can_id, self.extended, False)

    def with_data(self, data: bytes) -> FdFrame:
        return FdFrame(self.can_id, data, self.extended, self.brs, self.esi)

    def candump(self) -> str:
        """candump text: ``123##<flags><data>``, flags nibble 1 = BRS, 2 = ESI."""
        ident = f"{self.can_id:08X}" if self.extended else f"{self.can_id:03X}"
        return f"{ident}##{self.brs | self.esi << 1:X}{self.data.hex().upper()}"


_CANDUMP_FD_RE = re.compile(r"(?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})##(?P<flags>[0-9A-Fa-f])"
                            r"(?P<data>(?:[0-9A-Fa-f]{2}(?:\.?[0-9A-Fa-f]{2}){0,63})?)")


def fd_length(n_bytes: int) -> int:
    """The smallest CAN FD data length that holds ``n_bytes`` (the rest is padding)."""
    for length in FD_LENGTHS:
        if length >= n_bytes:
            return length
    raise InputError(f"a CAN FD frame carries at most 64 data bytes, got {n_bytes}")


def crc_width(n_bytes: int) -> int:
    return 17 if n_bytes <= 16 else 21


def crc_fd(bits: list[int], width: int, register: int | None = None) -> int:
    """CRC-17 or CRC-21 over a list of bits, one at a time; ISO starts the register at 1 followed by zeros."""
    poly = CRC17_POLY if width == 17 else CRC21_POLY
    top, mask = 1 << (width - 1), (1 << width) - 1
    crc = top if register is None else register
    for bit in bits:
        nxt = bit ^ bool(crc & top)
        crc = (crc << 1) & mask
        if nxt:
            crc ^= poly
    return crc


def _field(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def stuff_count_bits(stuffs: int) -> list[int]:
    """The SC field: Gray code of the dynamic stuff bits modulo 8, then even parity over those three bits."""
    gray = _field(GRAY[stuffs % 8], 3)
    return gray + [sum(gray) % 2]


def _unstuffed(frame: FdFrame) -> tuple[list[int], int]:
    """SOF..data without stuff bits, and how many of them belong to the arbitration phase (SOF..BRS)."""
    if frame.extended:  # base ID, SRR and IDE recessive, ID extension, RRS
        head = [0] + _field(frame.can_id >> 18, 11) + [1, 1] + _field(frame.can_id & 0x3FFFF, 18) + [0]
    else:  # ID, RRS, IDE
        head = [0] + _field(frame.can_id, 11) + [0, 0]
    head += [1, 0, int(frame.brs)]  # FDF recessive, res dominant, BRS
    body = [int(frame.esi)] + _field(frame.dlc, 4)
    for byte in frame.data:
        body += _field(byte, 8)
    return head + body, len(head)


@lru_cache(maxsize=4096)
def _layout(frame: FdFrame) -> tuple[str, int, int]:
    """(bits on the wire as '0'/'1', bits in the arbitration phase, bits in the data phase)."""
    bits, arb_len = _unstuffed(frame)
    out: list[int] = []
    arb_stuffs = stuffs = 0
    run_bit, run = -1, 0
    for i, bit in enumerate(bits):
        out.append(bit)
        run = run + 1 if bit == run_bit else 1
        run_bit = bit
        if run == 5 and i < len(bits) - 1:  # at the last data bit the fixed stuff bit takes its place
            out.append(1 - bit)
            run_bit, run = 1 - bit, 1
            stuffs += 1
            arb_stuffs += i < arb_len - 1  # a stuff bit after BRS is sent at the data bit rate
    sc = stuff_count_bits(stuffs)
    width = crc_width(len(frame.data))
    crc_field = sc + _field(crc_fd(out + sc, width), width)
    fixed: list[int] = []
    for i, bit in enumerate(crc_field):
        if i % 4 == 0:
            fixed.append(1 - (fixed[-1] if fixed else out[-1]))
        fixed.append(bit)
    tail = [1, 0, 1] + [1] * 7 + [1] * INTERMISSION_BITS  # CRC delimiter, ACK slot (acknowledged), ACK delimiter
    wire = out + fixed + tail
    nominal = arb_len + arb_stuffs + TAIL_BITS
    if not frame.brs:
        nominal, data = len(wire), 0
    else:
        data = len(wire) - nominal
    return "".join(map(str, wire)), nominal, data


def wire_bits(frame: FdFrame) -> str:
    """The frame as it appears on the bus, SOF through intermission (acknowledged), as '0'/'1'."""
    return _layout(frame)[0]


def phase_bits(frame: FdFrame) -> tuple[int, int]:
    """(bits at the arbitration bit rate, bits at the data bit rate) of this frame's real content."""
    _, nominal, data = _layout(frame)
    return nominal, data


def worst_phase_bits(extended: bool, n_bytes: int, brs: bool = True) -> tuple[int, int]:
    """Bits of an FD frame with this ID format and data length that bound its bus time at any bit rates.

    L stuffable bits (SOF..data) carry at most ⌊(L − 2)/4⌋ dynamic stuff bits (the first after five equal bits,
    then one every four, none after the last data bit). As many as possible are counted in the slower
    arbitration phase: ⌊(A − 2)/4⌋ of the A = 17 or 36 bits up to BRS, the rest in the data phase. A frame's
    data phase alone may hold more (when its arbitration phase holds fewer), never more in total or in time.
    """
    if n_bytes not in FD_LENGTHS:
        raise InputError(f"a CAN FD frame carries {', '.join(map(str, FD_LENGTHS))} data bytes, got {n_bytes}")
    arb = ARBITRATION_BITS[extended]
    stuffable = arb + CONTROL_DATA_BITS + 8 * n_bytes
    stuffs, arb_stuffs = (stuffable - 2) // 4, (arb - 2) // 4
    width = crc_width(n_bytes)
    crc_field = 4 + width + (6 if width == 17 else 7)
    nominal = arb + arb_stuffs + TAIL_BITS
    data = stuffable - arb + stuffs - arb_stuffs + crc_field
    return (nominal + data, 0) if not brs else (nominal, data)


def unstuffed_phase_bits(extended: bool, n_bytes: int, brs: bool = True) -> tuple[int, int]:
    """(arbitration-phase, data-phase) bits without dynamic stuff bits (fixed stuff bits are always there)."""
    arb = ARBITRATION_BITS[extended]
    width = crc_width(n_bytes)
    data = CONTROL_DATA_BITS + 8 * n_bytes + 4 + width + (6 if width == 17 else 7)
    return (arb + TAIL_BITS + data, 0) if not brs else (arb + TAIL_BITS, data)


def duration(phases: tuple[int, int], bitrate: int, data_bitrate: int | None) -> BitTime:
    """Bus time of (arbitration, data) phase bits, counted in arbitration bit times."""
    nominal, data = phases
    if not data:
        return nominal
    if data_bitrate is None:
        raise InputError("a CAN FD frame with BRS needs the bus's data bit rate")
    return bit_time(nominal + Fraction(data * bitrate, data_bitrate))


def time_bits(frame: FdFrame, bitrate: int, data_bitrate: int | None) -> BitTime:
    """Bus time of this frame's real content in arbitration bit times (a Fraction where not whole)."""
    return duration(phase_bits(frame), bitrate, data_bitrate)
