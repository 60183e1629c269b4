"""Classical CAN frames and their length on the wire: exact (real content), worst case and unstuffed.

The exact length needs the CRC-15 of the frame and the stuff bits over SOF..CRC, so it depends on the content.
python-can and cantools know nothing of bits on the wire, so this is written here, in C (``canhil._core``):
the bus engine needs the exact length of every frame it arbitrates, and a bit-at-a-time loop in Python was the
largest part of its cost. One routine builds the frame a bit at a time and either counts it
(:func:`exact_bits`, :func:`frame_bits`, :func:`frame_length`) or spells it out (:func:`wire_bits`).

All lengths include the 3-bit intermission, so a frame that starts at bit time ``t`` leaves the bus free
for the next start of frame at ``t + exact_bits(frame)``.
"""

from __future__ import annotations

from canhil._core import arbitration_key, crc15, frame_bits, frame_length, wire_bits
from canhil.bus.candump import CAN_EFF_MASK as EFF_MASK  # the masks live with the candump grammar
from canhil.bus.candump import CAN_SFF_MASK as SFF_MASK
from canhil.bus.candump import BadLine, format_frame, parse_frame
from canhil.errors import InputError
from canhil.record import Frozen

INTERMISSION_BITS = 3
# An error frame's fixed parts (here with the frame's other bit counts, not in canhil.bus.faults, so that a trace
# review counts them without importing the fault model and its random generator)
ERROR_FLAG_BITS = 6
ERROR_DELIMITER_BITS = 8
TAIL_BITS = 3 + 7 + INTERMISSION_BITS  # CRC delimiter, ACK slot, ACK delimiter; EOF; intermission (not stuffed)
HEADER_BITS = {False: 19, True: 39}  # SOF .. DLC: 1+11+1+1+1+4 and 1+11+1+1+18+1+1+1+4

__all__ = ["Frame", "arbitration_key", "check_identifier", "crc15", "exact_bits", "frame_bits", "frame_length",
           "unstuffed_bits", "wire_bits", "worst_bits", "worst_bits_for"]


def check_identifier(can_id: object, extended: bool) -> None:
    """An 11-bit or 29-bit identifier in range, for classical and CAN FD frames alike."""
    mask = EFF_MASK if extended else SFF_MASK
    if not isinstance(can_id, int) or not 0 <= can_id <= mask:
        kind = "29-bit" if extended else "11-bit"
        raise InputError(f"can_id {can_id!r} is not a valid {kind} identifier (0..0x{mask:X})")

class Frame(Frozen):
    """A classical CAN data or remote frame (no CAN FD).

    ``dlc`` is normalised at construction: ``None`` becomes ``len(data)``. A data frame's DLC equals its
    length, except that 8 data bytes may carry a raw DLC of 9..15 (candump ``_9``..``_F``). A remote frame has
    no data and any DLC 0..15 (it sends no data field whatever its DLC).
    """

    __slots__ = _fields = ("can_id", "data", "extended", "remote", "dlc")
    can_id: int
    data: bytes
    extended: bool
    remote: bool
    dlc: int

    def __init__(self, can_id: int, data: bytes = b"", extended: bool = False, remote: bool = False,
                 dlc: int | None = None) -> None:
        if not isinstance(data, bytes):
            data = bytes(data)
        check_identifier(can_id, extended)
        n = len(data)
        if n > 8:
            raise InputError(f"a classical CAN frame carries at most 8 data bytes, got {n}")
        if remote and n:
            raise InputError("a remote frame carries no data")
        if dlc is None:
            dlc = 0 if remote else n
        elif not isinstance(dlc, int) or not 0 <= dlc <= 15:
            raise InputError(f"dlc {dlc!r} is not 0..15")
        if not remote and dlc != n and not (n == 8 and dlc > 8):
            raise InputError(f"dlc {dlc} does not match {n} data bytes")
        setter = object.__setattr__  # written out, not _assign(locals()): a frame is built for every one sent
        setter(self, "can_id", can_id)
        setter(self, "data", data)
        setter(self, "extended", extended)
        setter(self, "remote", remote)
        setter(self, "dlc", dlc)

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
        return arbitration_key(self.can_id, self.extended, self.remote)



def exact_bits(frame: Frame) -> int:
    """Bits on the wire for this frame's real content: stuffing SOF..CRC, fixed tail, 3-bit intermission."""
    return frame_bits(frame)[0]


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
