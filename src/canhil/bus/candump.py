"""candump text, the one grammar canhil has for CAN frames as text: frames (``123#DEADBEEF``, as
``cansend`` takes them), log lines of ``candump -L`` (``(1436509052.249713) can0 044#2A366C2BBA``) and of
candump's screen output (default, ``-ta``/``-td``/``-tz``/``-tA``, as ``cantools decode`` reads them): the masks,
the parser (strict where can-utils is, each reject with its reason) and the formatter.

Written here rather than taken from python-can: python-can 4.6's ``CanutilsLogReader`` stops at the first bad
line with a bare ValueError (no line number), rejects ``.`` separators, ``_<dlc>`` suffixes and FD flag nibbles
A-F, and accepts odd-length hex silently. A review must count a bad line, say which and why, and go on.
cantools' log parser is tolerant but uses a regex per line and drops the reason.
"""

from __future__ import annotations

import re
from typing import NamedTuple

from canhil.errors import InputError

CAN_SFF_MASK = 0x7FF
CAN_EFF_MASK = 0x1FFFFFFF
CAN_ERR_FLAG = 0x20000000
# Linux <linux/can/error.h> error classes (the low bits of an error frame's ID)
CAN_ERR_PROT = 0x008
CAN_ERR_BUSERROR = 0x080
CAN_ERR_DLC = 8  # an error frame carries 8 data bytes
FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
MAX_SECONDS_DIGITS = 12  # up to the year 33658: anything longer is not a time a recorder wrote
_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")
_DATA = re.compile(r"(?:[0-9A-Fa-f]{2}(?:\.?[0-9A-Fa-f]{2})*)?", re.ASCII)  # '.' only between whole bytes
_STAMP = re.compile(rf"\((\d{{1,{MAX_SECONDS_DIGITS}}}\.\d+)\)", re.ASCII)
_CONTROL = re.compile(r"[\x00-\x08\x0a-\x1f\x7f]")


class BadLine(InputError):
    """Text that is not a frame in candump syntax; the message is the reason."""


class FrameText(NamedTuple):
    """The fields of a frame written ``ID#DATA``. ``can_id`` is without flag bits (an error frame's is its
    error classes); ``dlc`` is set only when it is not ``len(data)`` (remote frames, raw DLC 9..15);
    ``fd_flags`` is None for classical CAN, else the FD flags nibble (1 = BRS, 2 = ESI)."""

    can_id: int
    extended: bool
    data: bytes
    remote: bool = False
    error: bool = False
    fd_flags: int | None = None
    dlc: int | None = None


class LogFrame(NamedTuple):
    """One frame of a log: where it was read (line), when, on which channel, then :class:`FrameText`'s
    fields; ``direction`` is ``"R"``/``"T"`` when the log says (candump ``-x``)."""

    line: int
    timestamp: float
    channel: str
    can_id: int
    extended: bool
    data: bytes
    remote: bool = False
    error: bool = False
    fd_flags: int | None = None
    dlc: int | None = None
    direction: str | None = None


_new = tuple.__new__  # builds a LogFrame 4x faster than its keyword-checking constructor (hot path)


# -- frames: ID#DATA ----------------------------------------------------------------------------------------
def parse_frame(text: str) -> FrameText:
    """A frame in can-utils syntax: ``123#11.22``, ``1F334455#``, ``123#R``, ``123#R8_9``, ``123#<8 bytes>_C``,
    ``123##1<data>`` (CAN FD), ``20000080#<8 bytes>`` (error frame); :class:`BadLine` says why not."""
    ident_text, sep, body = text.partition("#")
    if not sep:
        raise BadLine(f"frame {text[:30]!r} has no '#'")
    can_id, extended, error = _identifier(ident_text)
    head = body[:1]
    if head == "#":
        if error:
            raise BadLine("an error frame is not a CAN FD frame")
        return _fd(can_id, extended, body[1:])
    if head in ("R", "r"):
        if error:
            raise BadLine("an error frame is not a remote frame")
        return FrameText(can_id, extended, b"", True, False, None, _remote_dlc(body[1:]))
    dlc = None
    if "_" in body:
        body, raw = body.split("_", 1)
        if len(raw) != 1 or raw not in "9ABCDEFabcdef":
            raise BadLine(f"DLC suffix _{raw[:4]} is not _9.._F")
        dlc = int(raw, 16)
    data = _data(body)
    if len(data) > 8:
        raise BadLine(f"{len(data)} data bytes in a classical CAN frame (at most 8)")
    if dlc is not None and len(data) != 8:
        raise BadLine("a DLC suffix needs 8 data bytes")
    if error and len(data) != CAN_ERR_DLC:
        raise BadLine("an error frame carries 8 data bytes")
    return FrameText(can_id, extended, data, False, error, None, dlc)


def _identifier(text: str) -> tuple[int, bool, bool]:
    """(ID without flags, extended, error frame) of 3 hex digits (11-bit) or 8 (29-bit or error flag)."""
    if not text:
        raise BadLine("the identifier before '#' is empty")
    if not _HEX_DIGITS.issuperset(text):
        raise BadLine(f"identifier {text[:12]!r} is not hexadecimal")
    ident = int(text, 16)
    if len(text) == 3:
        if ident > CAN_SFF_MASK:
            raise BadLine(f"3-digit identifier {text} exceeds 7FF")
        return ident, False, False
    if len(text) != 8:
        raise BadLine(f"identifier {text[:12]!r} must have 3 or 8 hex digits")
    if ident & CAN_ERR_FLAG:
        if ident & ~(CAN_ERR_FLAG | CAN_EFF_MASK):
            raise BadLine(f"identifier {text} carries unknown flag bits")
        return ident & CAN_EFF_MASK, False, True
    if ident > CAN_EFF_MASK:
        raise BadLine(f"identifier {text} carries unknown flag bits")
    return ident, True, False


def _data(text: str) -> bytes:
    if _DATA.fullmatch(text) is None:
        plain = text.replace(".", "")
        if not _HEX_DIGITS.issuperset(plain):
            raise BadLine("data has non-hex characters")
        if len(plain) % 2:
            raise BadLine("data has an odd number of hex digits")
        raise BadLine("data has a '.' that does not separate two whole bytes")
    return bytes.fromhex(text.replace(".", ""))


def _remote_dlc(text: str) -> int | None:
    """``R``, ``R0``..``R8`` and the raw DLC form ``R8_9``..``R8_F``, as can-utils writes them."""
    if not text:
        return 0
    if len(text) == 1 and text in "012345678":
        return int(text)
    if len(text) == 3 and text[:2] == "8_" and text[2] in "9ABCDEFabcdef":
        return int(text[2], 16)
    raise BadLine(f"remote frame DLC {text[:4]!r} is not 0..8 or 8_9..8_F")


def _fd(can_id: int, extended: bool, body: str) -> FrameText:
    flags_text, hex_text = body[:1], body[1:]
    if not flags_text or flags_text not in "0123456789ABCDEFabcdef":
        raise BadLine("CAN FD frame lacks its flags nibble")
    data = _data(hex_text)
    if len(data) not in FD_LENGTHS:
        raise BadLine(f"{len(data)} data bytes is not a CAN FD length")
    return FrameText(can_id, extended, data, False, False, int(flags_text, 16), None)


def format_frame(can_id: int, data: bytes = b"", *, extended: bool = False, remote: bool = False,
                 dlc: int | None = None, fd_flags: int | None = None, error: bool = False) -> str:
    """A frame as candump prints it (inverse of :func:`parse_frame`): 3 hex digits for 11-bit IDs, 8 for
    29-bit and error frames, uppercase, no separators; a remote DLC 1..8 after ``R``, a raw DLC 9..15 as
    ``_9``..``_F`` after 8 bytes (remote: ``R8_9``)."""
    if error:
        return f"{CAN_ERR_FLAG | can_id:08X}#{data.hex().upper()}"
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    if fd_flags is not None:
        return f"{ident}##{fd_flags:X}{data.hex().upper()}"
    raw = f"_{dlc:X}" if dlc is not None and dlc > 8 else ""
    if remote:
        return f"{ident}#R" + ("" if not dlc else f"{min(dlc, 8)}{raw}")
    return f"{ident}#{data.hex().upper()}{raw}"


# -- log lines ----------------------------------------------------------------------------------------------
def parse_line(text: str, number: int = 0) -> LogFrame:
    """One line of a candump log, ``-L`` or screen output; :class:`BadLine` says why not.

    The plain ``-L`` data frame (no flags, separators or suffixes) takes a short path; everything else, and
    every line that fails, goes through the full grammar, which also finds the reason. The trace tools read
    plain lines a chunk at a time in compiled code (``canhil._tracecore``, ``scan_plain``) and hand every other
    line here: what it accepts, this function reads the same way (the trace tests check both agree).
    """
    try:
        stamp, channel, frame = text.split()
        ident_text, sep, body = frame.partition("#")
        n = len(ident_text)
        if sep and (n == 3 or n == 8) and _STAMP.fullmatch(stamp) and _HEX_DIGITS.issuperset(ident_text) \
                and _CONTROL.search(text.rstrip("\r\n")) is None:
            ident = int(ident_text, 16)
            data = bytes.fromhex(body)  # fails on R, #, '.', '_': those take the full grammar
            if len(data) <= 8 and ident <= (CAN_SFF_MASK if n == 3 else CAN_EFF_MASK):
                return _new(LogFrame, (number, float(stamp[1:-1]), channel, ident, n == 8, data,
                                       False, False, None, None, None))
    except ValueError:
        pass
    return _parse_checked(text, number)


def _parse_checked(text: str, number: int) -> LogFrame:
    line = text.rstrip("\r\n")
    control = _CONTROL.search(line)
    if control is not None:
        raise BadLine(f"control character 0x{ord(control.group()):02X} in the line")
    parts = line.split()
    if any(p.startswith("[") and p.endswith("]") for p in parts[1:8]):
        return _screen_line(parts, number)
    if len(parts) in (3, 4):
        return _log_line(parts, number)
    raise BadLine("expected '(timestamp) channel frame'")


def _log_line(parts: list[str], number: int) -> LogFrame:
    """``(seconds.fraction) channel frame [R|T]``: candump ``-L``."""
    stamp, channel, frame = parts[0], parts[1], parts[2]
    if stamp[:1] != "(" or stamp[-1:] != ")":
        raise BadLine("expected '(timestamp) channel frame'")
    timestamp = _seconds(stamp)
    direction = parts[3] if len(parts) == 4 else None
    if direction is not None and direction not in ("R", "T"):
        raise BadLine(f"unexpected text {direction[:20]!r} after the frame")
    f = parse_frame(frame)
    return _new(LogFrame, (number, timestamp, channel, *f, direction))


def _seconds(stamp: str) -> float:
    """``(seconds.fraction)``: digits only (no sign, exponent or ``_``), as candump writes it."""
    if _STAMP.fullmatch(stamp) is None:
        inner = stamp[1:-1]
        if re.fullmatch(r"\d+\.\d+", inner):
            raise BadLine(f"timestamp {stamp[:30]!r} has more than {MAX_SECONDS_DIGITS} digits of seconds")
        raise BadLine(f"timestamp {stamp[:30]!r} is not (seconds.fraction)")
    return float(stamp[1:-1])


def _screen_line(parts: list[str], number: int) -> LogFrame:
    """candump's screen output: ``[(time)] channel [RX|TX - -] ID [len] bytes|remote request ['ascii']
    [ERRORFRAME ...]`` with a time of ``-ta``/``-td``/``-tz`` (seconds, taken as they are) or ``-tA`` (local
    date and time); 0.0 without a time."""
    timestamp = 0.0
    if parts[0].startswith("("):
        if not parts[0].endswith(")") and len(parts) > 1 and parts[1].endswith(")"):
            stamp = parts.pop(0) + " " + parts.pop(0)
            import datetime  # here, not at the top: only a -tA log needs it, and every command imports this module

            try:
                timestamp = datetime.datetime.strptime(stamp, "(%Y-%m-%d %H:%M:%S.%f)").timestamp()
            except ValueError:
                raise BadLine(f"timestamp {stamp[:30]!r} is not (YYYY-MM-DD HH:MM:SS.ffffff)") from None
        else:
            timestamp = _seconds(parts.pop(0))
    if len(parts) < 3:
        raise BadLine("expected 'channel ID [length] data'")
    channel = parts.pop(0)
    direction = None
    if parts[0] in ("RX", "TX"):  # candump -x: direction, then the BRS and ESI columns
        direction = parts[0][0]
        del parts[:3]
    if len(parts) < 2:
        raise BadLine("expected 'channel ID [length] data'")
    can_id, extended, error = _identifier(parts[0])
    length_text = parts[1]
    if not (length_text.startswith("[") and length_text.endswith("]") and length_text[1:-1].isdigit()):
        raise BadLine(f"length {length_text[:8]!r} is not [digits]")
    length = int(length_text[1:-1])
    rest = parts[2:]
    if rest[:2] == ["remote", "request"]:
        if length > 8:
            raise BadLine(f"remote frame length {length} is not 0..8")
        return _new(LogFrame, (number, timestamp, channel, can_id, extended, b"", True, False, None, length,
                               direction))
    data_tokens = rest[:length]
    if len(data_tokens) < length or not all(len(t) == 2 and _HEX_DIGITS.issuperset(t) for t in data_tokens):
        raise BadLine(f"length [{length}] but not {length} bytes of two hex digits")
    tail = rest[length:]
    if tail and not (tail[0].startswith("'") or tail[0] == "ERRORFRAME"):
        raise BadLine(f"unexpected text {tail[0][:20]!r} after the data")
    if length > 8 and length not in FD_LENGTHS:
        raise BadLine(f"{length} data bytes is not a CAN FD length")
    if error and length != CAN_ERR_DLC:
        raise BadLine("an error frame carries 8 data bytes")
    fd_flags = 0 if length > 8 else None
    return _new(LogFrame, (number, timestamp, channel, can_id, extended, bytes.fromhex("".join(data_tokens)),
                           False, error, fd_flags, None, direction))


def candump_line(frame: LogFrame) -> str:
    """The candump ``-L`` line of a frame (as candump prints it)."""
    _, timestamp, channel, can_id, extended, data, remote, error, fd_flags, dlc, direction = frame
    body = format_frame(can_id, data, extended=extended, remote=remote, dlc=dlc, fd_flags=fd_flags, error=error)
    tail = f" {direction}" if direction else ""
    return f"({timestamp:.6f}) {channel} {body}{tail}"
