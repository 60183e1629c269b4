"""candump ``-L`` log files: ``(1436509052.249713) can0 044#2A366C2BBA``, one frame per line.

The reader is written here rather than taken from python-can: python-can 4.6's ``CanutilsLogReader`` stops at
the first bad line with a bare ValueError (no line number), rejects ``.`` separators, ``_<dlc>`` suffixes and
FD flag nibbles A-F, and accepts odd-length hex silently. A review must count a bad line, say which and why,
and go on. cantools' log parser is tolerant but uses a regex per line and drops the reason.
"""

from __future__ import annotations

import functools
import math
import os
import re
from typing import Any, NamedTuple

from canhil.errors import FileAccessError, InputError

CAN_ERR_FLAG = 0x20000000
CAN_EFF_FLAG = 0x80000000
# Linux <linux/can/error.h> error classes (the low bits of an error frame's ID)
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100


def format_frame(can_id: int, data: bytes = b"", *, extended: bool = False, remote: bool = False,
                 dlc: int | None = None) -> str:
    """candump frame text: 3 hex digits for 11-bit IDs, 8 for 29-bit, uppercase; ``R``/``R<dlc>`` remote."""
    head = f"{can_id:08X}" if extended else f"{can_id:03X}"
    if remote:
        return f"{head}#R" if not dlc else f"{head}#R{dlc:X}"
    return f"{head}#{data.hex().upper()}"


def frame_text(frame: Any) -> str:
    """The candump text of a frame: its own ``candump()`` if it has one (``canhil.bus.frame.Frame``)."""
    if hasattr(frame, "candump"):
        return frame.candump()
    return format_frame(frame.can_id, bytes(frame.data), extended=frame.extended, remote=frame.remote,
                        dlc=getattr(frame, "dlc", None))


class CandumpWriter:
    """Writes candump ``-L`` lines, readable unchanged by canplayer, log2asc, python-can and cantools.

    Lines are buffered and written out every ``flush_lines`` lines or when the timestamps have advanced
    ``flush_interval_s`` since the last write-out, whichever comes first, so a killed writer loses at most
    that much; ``flush()`` (called by the ECU on shutdown) and ``close()`` write out the rest.
    """

    def __init__(self, path: str | os.PathLike[str], channel: str = "can0", *,
                 flush_interval_s: float = 0.1, flush_lines: int = 100) -> None:
        if not channel or any(ch.isspace() for ch in channel):
            raise InputError(f"candump channel name must be one word, got {channel!r}")
        self.path = os.fspath(path)
        self.channel = channel
        self.flush_interval_s = flush_interval_s
        self.flush_lines = max(1, int(flush_lines))
        try:
            self._file = open(self.path, "w", encoding="ascii", newline="\n")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise FileAccessError(f"cannot write trace {self.path}: {exc.strerror or exc}") from None
        self._pending = 0
        self._last_flush_s: float | None = None
        self.lines = 0

    def write(self, timestamp_s: float, frame: Any) -> None:
        """One frame at ``timestamp_s`` (seconds; the end of frame in canhil's traces)."""
        self._write_line(timestamp_s, frame_text(frame))

    def write_error(self, timestamp_s: float, data: bytes = bytes(8),
                    class_bits: int = CAN_ERR_PROT | CAN_ERR_BUSERROR) -> None:
        """An error frame as candump logs it: ID ``20000000 | class bits`` (8 hex digits), 8 data bytes.

        The default classes are what Linux reports for a bus error (protocol violation); python-can's reader
        recognises an error frame only when ``CAN_ERR_BUSERROR`` is among them.
        """
        if len(data) != 8:
            raise InputError(f"error frame data must be 8 bytes, got {len(data)}")
        can_id = CAN_ERR_FLAG | (class_bits & 0x1FFFFFFF)
        self._write_line(timestamp_s, f"{can_id:08X}#{bytes(data).hex().upper()}")

    def _write_line(self, timestamp_s: float, text: str) -> None:
        if self._file.closed:
            raise InputError(f"trace {self.path} is already closed")
        self._file.write(f"({timestamp_s:.6f}) {self.channel} {text}\n")
        self.lines += 1
        self._pending += 1
        if self._last_flush_s is None:
            self._last_flush_s = timestamp_s
        if self._pending >= self.flush_lines or timestamp_s - self._last_flush_s >= self.flush_interval_s:
            self.flush()
            self._last_flush_s = timestamp_s

    def flush(self) -> None:
        if self._file.closed:
            return
        try:
            self._file.flush()
        except OSError as exc:
            raise FileAccessError(f"cannot write trace {self.path}: {exc.strerror or exc}") from None
        self._pending = 0

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()

    def __enter__(self) -> CandumpWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- reading ----------------------------------------------------------------------------------------------------
CAN_SFF_MASK = 0x7FF
CAN_EFF_MASK = 0x1FFFFFFF
FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")


class LogFrame(NamedTuple):
    """One frame of a log. ``can_id`` is without flag bits; ``dlc`` is set only when it is not ``len(data)``
    (remote frames, raw DLC 9..15); ``fd_flags`` is None for classical CAN, else the FD flags nibble."""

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


class BadLine(ValueError):
    """A log line that is not a frame; the message is the reason."""


def parse_line(text: str, number: int = 0) -> LogFrame:
    """Parse one candump ``-L`` line (every variant candump writes); :class:`BadLine` says why not.

    The plain data frame (no flags, separators or suffixes) takes a short path; everything else, and every
    line that fails, goes through :func:`_parse_checked`, which also finds the reason.
    """
    try:
        stamp, channel, frame = text.split()
        ident_text, _, body = frame.partition("#")
        n = len(ident_text)
        if stamp[0] == "(" and stamp[-1] == ")" and (n == 3 or n == 8) and _HEX_DIGITS.issuperset(ident_text):
            ident = int(ident_text, 16)
            data = bytes.fromhex(body)  # fails on R, #, '.', '_': those take the checked path
            timestamp = float(stamp[1:-1])
            if len(data) <= 8 and ident <= (CAN_SFF_MASK if n == 3 else CAN_EFF_MASK) \
                    and timestamp - timestamp == 0.0:  # false for inf and nan
                return _new(LogFrame, (number, timestamp, channel, ident, n == 8, data,
                                       False, False, None, None, None))
    except ValueError:
        pass
    return _parse_checked(text, number)


@functools.cache
def line_pattern(channel: str | None = None, *, head: bool = False) -> re.Pattern[str]:
    """A pattern with one match per line of a block of text, for reading many lines with one call.

    The plain data frame line ``(digits.digits) channel ID#HEX`` gives ``(timestamp, channel, identifier,
    hex payload)``, or with ``head`` ``(line, identifier, hex payload)``: the line without its line end as
    ``str.rstrip`` leaves it. Any other line gives empty strings: ``[^\\n]*\\n`` matches it, so matches and
    lines pair up in order; only a last line without a line end is not matched.

    What the plain form accepts, :func:`parse_line` reads the same way: a finite timestamp in parentheses, a
    channel of printable non-space characters (``str.split`` would not split it; ``channel`` allows only
    that one), 3 or 8 uppercase hex digits, then hex digits (``bytes.fromhex`` checks there is an even number
    of them) and spaces or tabs only. The identifier's range is still to be checked.
    """
    stamp = r"\(\d++\.\d++\)" if head else r"\((\d++\.\d++)\)"
    chan = re.escape(channel) if channel is not None else "[!-~]++"
    plain = f"{stamp} {chan if head else f'({chan})'} ([0-9A-F]{{3}}|[0-9A-F]{{8}})#([0-9A-Fa-f]*+)"
    if head:
        plain = f"({plain})"
    # No "^" needed: every match ends with a line's "\n" and the second branch matches at any line start, so
    # findall's matches follow each other from line start to line start. "++"/"*+" never give back.
    return re.compile(rf"(?:{plain}[ \t]*+\n|[^\n]*+\n)", re.ASCII)


def plain_fields(found: list[tuple[str, ...]], lines: int, groups: int) -> list[tuple[str, ...]]:
    """``findall`` of :func:`line_pattern` padded to one entry per line (a last line without a line end)."""
    if len(found) < lines:
        found += [("",) * groups] * (lines - len(found))
    return found


def _parse_checked(text: str, number: int) -> LogFrame:
    parts = text.split()
    if not 3 <= len(parts) <= 4 or parts[0][0] != "(" or parts[0][-1] != ")":
        raise BadLine("expected '(timestamp) channel frame'")
    stamp, channel, frame = parts[0], parts[1], parts[2]
    try:
        timestamp = float(stamp[1:-1])
    except ValueError:
        raise BadLine(f"timestamp {stamp[:30]!r} is not a number") from None
    if not math.isfinite(timestamp):
        raise BadLine(f"timestamp {stamp[:30]!r} is not finite")
    direction = parts[3] if len(parts) == 4 else None
    if direction is not None and direction not in ("R", "T"):
        raise BadLine(f"unexpected text {direction[:20]!r} after the frame")
    sep = frame.find("#")
    if sep < 0:
        raise BadLine(f"frame {frame[:30]!r} has no '#'")
    ident_text, body = frame[:sep], frame[sep + 1 :]
    if not _HEX_DIGITS.issuperset(ident_text):
        raise BadLine(f"identifier {ident_text[:12]!r} is not hexadecimal")
    ident = int(ident_text, 16)
    error = False
    if len(ident_text) == 3:
        extended = False
        if ident > CAN_SFF_MASK:
            raise BadLine(f"3-digit identifier {ident_text} exceeds 7FF")
    elif len(ident_text) == 8:
        extended = True
        if ident & CAN_ERR_FLAG:
            error, extended = True, False
            ident &= CAN_EFF_MASK
        elif ident > CAN_EFF_MASK:
            raise BadLine(f"identifier {ident_text} carries unknown flag bits")
    else:
        raise BadLine(f"identifier {ident_text[:12]!r} must have 3 or 8 hex digits")
    head = body[:1]
    if head == "#":
        return _fd(number, timestamp, channel, ident, extended, body, direction)
    if head == "R" or head == "r":
        return _new(LogFrame, (number, timestamp, channel, ident, extended, b"", True, False, None,
                               _remote_dlc(body[1:]), direction))
    dlc = None
    if "_" in body:
        body, raw = body.split("_", 1)
        if len(raw) != 1 or raw not in "9ABCDEFabcdef":
            raise BadLine(f"DLC suffix _{raw[:4]} is not _9.._F")
        dlc = int(raw, 16)
    if "." in body:
        body = body.replace(".", "")
    try:
        data = bytes.fromhex(body)
    except ValueError:
        reason = "an odd number of hex digits" if len(body) % 2 else "non-hex characters"
        raise BadLine(f"data has {reason}") from None
    if len(data) > 8:
        raise BadLine(f"{len(data)} data bytes in a classical CAN frame (at most 8)")
    if dlc is not None and len(data) != 8:
        raise BadLine("a DLC suffix needs 8 data bytes")
    if error and len(data) != 8:
        raise BadLine("an error frame carries 8 data bytes")
    return _new(LogFrame, (number, timestamp, channel, ident, extended, data, False, error, None, dlc, direction))


def _remote_dlc(text: str) -> int | None:
    """``R``, ``R7``, and the raw DLC form ``R8_9``."""
    if not text:
        return 0
    if "_" in text:
        text = text.split("_", 1)[1]
    if len(text) != 1 or text not in "0123456789ABCDEFabcdef":
        raise BadLine(f"remote frame DLC {text[:4]!r} is not one hex digit")
    return int(text, 16)


def _fd(number: int, timestamp: float, channel: str, ident: int, extended: bool, body: str,
        direction: str | None) -> LogFrame:
    flags_text, hex_text = body[1:2], body[2:]
    if not flags_text or flags_text not in "0123456789ABCDEFabcdef":
        raise BadLine("CAN FD frame lacks its flags nibble")
    try:
        data = bytes.fromhex(hex_text.replace(".", ""))
    except ValueError:
        raise BadLine("CAN FD data is not an even number of hex digits") from None
    if len(data) not in FD_LENGTHS:
        raise BadLine(f"{len(data)} data bytes is not a CAN FD length")
    return LogFrame(number, timestamp, channel, ident, extended, data, False, False, int(flags_text, 16), None,
                    direction)


def candump_line(frame: LogFrame) -> str:
    """The candump ``-L`` line of a frame (as candump prints it, uppercase, no separators)."""
    if frame.error:
        body = f"{CAN_ERR_FLAG | frame.can_id:08X}#{frame.data.hex().upper()}"
    else:
        ident = f"{frame.can_id:08X}" if frame.extended else f"{frame.can_id:03X}"
        if frame.remote:
            body = f"{ident}#R" + (f"{frame.dlc:X}" if frame.dlc else "")
        elif frame.fd_flags is not None:
            body = f"{ident}##{frame.fd_flags:X}{frame.data.hex().upper()}"
        else:
            body = f"{ident}#{frame.data.hex().upper()}" + (f"_{frame.dlc:X}" if frame.dlc else "")
    tail = f" {frame.direction}" if frame.direction else ""
    return f"({frame.timestamp:.6f}) {frame.channel} {body}{tail}"
