"""Classical CAN frames and their length on the wire: exact (real content), worst case and unstuffed.

The exact length needs the CRC-15 of the frame and the stuff bits over SOF..CRC, so it depends on the content.
python-can and cantools know nothing of bits on the wire, so this is written here. The fast path
(:func:`exact_bits`) works a byte at a time from two small tables (CRC-15 per byte; stuffing per
(run state, byte)) and caches the header part per (ID, flags, DLC); :func:`wire_bits` builds the same frame a
bit at a time, plainly, and is the reference the fast path is tested against.

All lengths include the 3-bit intermission, so a frame that starts at bit time ``t`` leaves the bus free
for the next start of frame at ``t + exact_bits(frame)``.
"""

from __future__ import annotations

from dataclasses import dataclass

from canhil.bus.candump import CAN_EFF_MASK as EFF_MASK  # the masks live with the candump grammar
from canhil.bus.candump import CAN_SFF_MASK as SFF_MASK
from canhil.bus.candump import BadLine, format_frame, parse_frame
from canhil.errors import InputError

CRC15_POLY = 0x4599
INTERMISSION_BITS = 3
TAIL_BITS = 3 + 7 + INTERMISSION_BITS  # CRC delimiter, ACK slot, ACK delimiter; EOF; intermission (not stuffed)
HEADER_BITS = {False: 19, True: 39}  # SOF .. DLC: 1+11+1+1+1+4 and 1+11+1+1+18+1+1+1+4



def check_identifier(can_id: object, extended: bool) -> None:
    """An 11-bit or 29-bit identifier in range, for classical and CAN FD frames alike."""
    mask = EFF_MASK if extended else SFF_MASK
    if not isinstance(can_id, int) or not 0 <= can_id <= mask:
        kind = "29-bit" if extended else "11-bit"
        raise InputError(f"can_id {can_id!r} is not a valid {kind} identifier (0..0x{mask:X})")

@dataclass(frozen=True, slots=True)
class Frame:
    """A classical CAN data or remote frame (no CAN FD).

    ``dlc`` is normalised at construction: ``None`` becomes ``len(data)``. A data frame's DLC equals its
    length, except that 8 data bytes may carry a raw DLC of 9..15 (candump ``_9``..``_F``). A remote frame has
    no data and any DLC 0..15 (it sends no data field whatever its DLC).
    """

    can_id: int
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    dlc: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.data, bytes):
            object.__setattr__(self, "data", bytes(self.data))
        check_identifier(self.can_id, self.extended)
        n = len(self.data)
        if n > 8:
            raise InputError(f"a classical CAN frame carries at most 8 data bytes, got {n}")
        if self.remote and n:
            raise InputError("a remote frame carries no data")
        dlc = (0 if self.remote else n) if self.dlc is None else self.dlc
        if not isinstance(dlc, int) or not 0 <= dlc <= 15:
            raise InputError(f"dlc {dlc!r} is not 0..15")
        if not self.remote and dlc != n and not (n == 8 and dlc > 8):
            raise InputError(f"dlc {dlc} does not match {n} data bytes")
        object.__setattr__(self, "dlc", dlc)

    @classmethod
    def parse(cls, text: str) -> Frame:
        """Read candump syntax: ``123#DEADBEEF``, ``1F334455#11.22``, ``123#R``, ``123#R7``, ``…#…_9``."""
        try:
            f = parse_frame(text.strip())
        except BadLine as exc:
            raise InputError(f"{text!r} is not a classical CAN frame in candump syntax ({exc}; e.g. 123#DEADBEEF, "
                             "1F334455#11, 123#R)") from None
        if f.fd_flags is not None:
            raise InputError(f"{text!r}: CAN FD frames are not supported (classical CAN only)")
        if f.error:
            raise InputError(f"{text!r}: identifier carries the error flag (error frames are not data frames)")
        return cls(f.can_id, f.data, f.extended, f.remote, f.dlc)

    def candump(self) -> str:
        """The candump text of this frame (inverse of :meth:`parse`; uppercase, no separators)."""
        return format_frame(self.can_id, self.data, extended=self.extended, remote=self.remote, dlc=self.dlc)

    def with_data(self, data: bytes) -> Frame:
        """This frame with other data bytes of the same length.

        Skips re-validating what cannot have changed: periodic senders make one frame per release, and
        validation is half the cost of a new ``Frame``.
        """
        if type(data) is not bytes or len(data) != len(self.data) or self.remote:
            return Frame(self.can_id, data, self.extended, self.remote)
        new = object.__new__(Frame)
        setter = object.__setattr__
        setter(new, "can_id", self.can_id)
        setter(new, "data", data)
        setter(new, "extended", self.extended)
        setter(new, "remote", False)
        setter(new, "dlc", self.dlc)
        return new

    @property
    def arbitration_key(self) -> int:
        """Arbitration bits as one integer: the smaller key wins (dominant 0 wins bit by bit)."""
        return _header(self.can_id, self.extended, self.remote, self.dlc)[0]



def arbitration_key(can_id: int, extended: bool = False, remote: bool = False) -> int:
    """The arbitration bits of a frame as an integer, aligned so 11-bit and 29-bit frames compare correctly.

    Layout (32 bits): base ID (11) | RTR or SRR (1) | IDE (1) | ID extension (18) | RTR of extended (1).
    SRR and IDE are recessive in extended frames, so an 11-bit data frame beats an extended frame with the
    same base ID; a data frame beats a remote frame with the same ID.
    """
    if extended:
        return (can_id >> 18) << 21 | 3 << 19 | (can_id & 0x3FFFF) << 1 | int(remote)
    return can_id << 21 | int(remote) << 20


# -- plain reference: every bit -------------------------------------------------------------------------
def _header_bitlist(can_id: int, extended: bool, remote: bool, dlc: int) -> list[int]:
    def field(value: int, width: int) -> list[int]:
        return [(value >> i) & 1 for i in range(width - 1, -1, -1)]

    rtr = int(remote)
    if extended:
        arb = field(can_id >> 18, 11) + [1, 1] + field(can_id & 0x3FFFF, 18) + [rtr] + [0, 0]
    else:
        arb = field(can_id, 11) + [rtr] + [0, 0]
    return [0] + arb + field(dlc, 4)


def crc15(bits: list[int], crc: int = 0) -> int:
    """CRC-15 (CAN) over a list of bits, one bit at a time."""
    for bit in bits:
        nxt = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= CRC15_POLY
    return crc


def _stuff(bits: list[int]) -> list[int]:
    """Insert a complementary bit after five equal bits; the stuff bit starts the next run."""
    out: list[int] = []
    run_bit, run = -1, 0
    for bit in bits:
        out.append(bit)
        run = run + 1 if bit == run_bit else 1
        run_bit = bit
        if run == 5:
            out.append(1 - bit)
            run_bit, run = 1 - bit, 1
    return out


def wire_bits(frame: Frame) -> str:
    """The frame as it appears on the bus, SOF through intermission, as a string of '0'/'1' (acknowledged).

    Plain bit-by-bit construction, kept as the reference for :func:`exact_bits` and for showing a frame.
    """
    bits = _header_bitlist(frame.can_id, frame.extended, frame.remote, frame.dlc)
    for byte in b"" if frame.remote else frame.data:
        bits += [(byte >> i) & 1 for i in range(7, -1, -1)]
    crc = crc15(bits)
    bits += [(crc >> i) & 1 for i in range(14, -1, -1)]
    tail = [1, 0, 1] + [1] * 7 + [1] * INTERMISSION_BITS
    return "".join(map(str, _stuff(bits) + tail))


# -- fast path: a byte at a time ------------------------------------------------------------------------
# Stuffing state after a bit: the last bit b and its run length r (1..4; a run of 5 is stuffed at once),
# kept as (b*4 + r-1) << 8 so that ``state | byte`` indexes the table directly.
# Table entry: stuffs << 11 | next state.


def _stuff_step(state: int, value: int, width: int) -> int:
    b, r = state >> 2, (state & 3) + 1
    stuffs = 0
    for i in range(width - 1, -1, -1):
        bit = (value >> i) & 1
        r = r + 1 if bit == b else 1
        b = bit
        if r == 5:
            stuffs += 1
            b, r = 1 - bit, 1
    return stuffs << 11 | (b * 4 + r - 1) << 8


def _crc_byte_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 7
        for _ in range(8):
            crc = (crc << 1) ^ (0xC599 if crc & 0x4000 else 0)
        table.append(crc & 0x7FFF)
    return table


_CRC8 = _crc_byte_table()
_STUFF8 = [_stuff_step(s, v, 8) for s in range(8) for v in range(256)]
_STUFF7 = [_stuff_step(s, v, 7) for s in range(8) for v in range(128)]
_HEADERS: dict[tuple[int, bool, bool, int], tuple[int, int, int, int]] = {}
_HEADER_CACHE_MAX = 8192


def _header(can_id: int, extended: bool, remote: bool, dlc: int) -> tuple[int, int, int, int]:
    """(arbitration key, CRC register, stuff state, stuff bits) after SOF..DLC, cached per header."""
    key = (can_id, extended, remote, dlc)
    hit = _HEADERS.get(key)
    if hit is not None:
        return hit
    bits = _header_bitlist(can_id, extended, remote, dlc)
    stuffed = _stuff(bits)
    b = stuffed[-1]
    r = 1
    while r < len(stuffed) and stuffed[-1 - r] == b:
        r += 1
    entry = (
        arbitration_key(can_id, extended, remote),
        crc15(bits),
        (b * 4 + r - 1) << 8,
        len(stuffed) - len(bits),
    )
    if len(_HEADERS) >= _HEADER_CACHE_MAX:
        _HEADERS.clear()  # random-ID fuzzing must not grow memory; real buses have few IDs
    _HEADERS[key] = entry
    return entry


def exact_bits(frame: Frame) -> int:
    """Bits on the wire for this frame's real content: stuffing SOF..CRC, fixed tail, 3-bit intermission."""
    return _exact_and_key(frame)[0]


def _exact_and_key(frame: Frame) -> tuple[int, int]:
    """(exact bits, arbitration key): the engine needs both, and both come from the cached header."""
    can_id, extended, remote, dlc = frame.can_id, frame.extended, frame.remote, frame.dlc
    key, crc, state, stuffs = _HEADERS.get((can_id, extended, remote, dlc)) or _header(can_id, extended, remote, dlc)
    data = b"" if remote else frame.data
    crc8, stuff8 = _CRC8, _STUFF8
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ crc8[((crc >> 7) ^ byte) & 0xFF]
        entry = stuff8[state | byte]
        stuffs += entry >> 11
        state = entry & 0x700
    entry = _STUFF7[(state >> 1) | (crc >> 8)]
    stuffs += entry >> 11
    stuffs += stuff8[(entry & 0x700) | (crc & 0xFF)] >> 11
    return (67 if extended else 47) + 8 * len(data) + stuffs, key


def unstuffed_bits(frame: Frame) -> int:
    """Bits without stuff bits: 47 + 8n (11-bit) or 67 + 8n (29-bit); n = 0 for remote frames."""
    n = 0 if frame.remote else len(frame.data)
    return HEADER_BITS[frame.extended] + 15 + TAIL_BITS + 8 * n


def worst_bits_for(extended: bool, n_bytes: int) -> int:
    """Worst-case length (Davis et al. 2007): g + 8n + 13 + ⌊(g + 8n − 1)/4⌋, g = 34 or 54 stuffable bits."""
    g = 54 if extended else 34
    return g + 8 * n_bytes + 13 + (g + 8 * n_bytes - 1) // 4


def worst_bits(frame: Frame) -> int:
    """Worst-case length of a frame with this ID format and data length (remote: no data field)."""
    return worst_bits_for(frame.extended, 0 if frame.remote else len(frame.data))
