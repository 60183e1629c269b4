"""Reading a log of any format as a stream of :class:`LogFrame`, counting what could not be read.

candump text (``.log``, ``.txt``, anything not listed below, or ``-`` for stdin) goes through canhil's own
tolerant reader; ``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.db`` and ``.mf4`` go through python-can's readers,
chosen by suffix as python-can does. A ``.gz`` suffix means compressed: the suffix before it decides.
"""

from __future__ import annotations

import gzip
import io
import itertools
import os
import re
import sys
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from canhil._tracecore import plain_frames
from canhil.bus.candump import CAN_EFF_MASK, CAN_ERR_DLC, FD_LENGTHS, BadLine, LogFrame, candump_line, parse_line
from canhil.errors import FileAccessError, InputError
from canhil.files import check_regular

_new = tuple.__new__  # builds a LogFrame 4x faster than its keyword-checking constructor (hot path)

PYTHON_CAN_SUFFIXES = (".asc", ".blf", ".csv", ".trc", ".db", ".mf4")  # as canhil.bus.tracelog writes them
CHUNK_CHARS = 1 << 16  # text read at a time (about 1500 lines)
CHUNK_FRAMES = 1000  # frames of a python-can log given at a time
MAX_EXAMPLES = 50  # bad lines kept with their text; all are counted
_SNIPPET = 60
_QUOTED = re.compile(r"'[^']*'")  # reasons are counted without the quoted text that varies per line


@dataclass
class ReadReport:
    """What reading a log found besides frames: bad lines (counted, the first few kept), truncation."""

    path: str
    lines: int = 0
    frames: int = 0
    bad: int = 0
    reasons: Counter[str] = field(default_factory=Counter)
    examples: list[tuple[int, str, str]] = field(default_factory=list)  # (line, reason, text)
    truncated: bool = False
    truncated_detail: str = ""

    def add_bad(self, line: int, reason: str, text: str) -> None:
        self.bad += 1
        self.reasons[_QUOTED.sub("…", reason)] += 1
        if len(self.examples) < MAX_EXAMPLES:
            shown = "".join(ch if " " <= ch <= "~" else "?" for ch in text.rstrip("\r\n"))[:_SNIPPET]
            self.examples.append((line, reason, shown))

    @property
    def ok(self) -> bool:
        return self.bad == 0 and not self.truncated and self.frames > 0

    def problems(self) -> list[str]:
        """One line per problem, each naming the file and line."""
        out = [f"{self.path}:{line}: bad line ({reason}): {text!r}" for line, reason, text in self.examples]
        if self.bad > len(self.examples):
            out.append(f"{self.path}: ... and {self.bad - len(self.examples)} more bad lines")
        if self.truncated:
            out.append(f"{self.path}: truncated: {self.truncated_detail}")
        if self.lines == 0:
            out.append(f"{self.path}: empty log")
        elif self.frames == 0:
            out.append(f"{self.path}: no frames in {self.lines} lines (not a candump -L log?)")
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "lines": self.lines, "frames": self.frames, "bad_lines": self.bad, "truncated": self.truncated,
            "bad_line_reasons": dict(self.reasons),
            "bad_line_examples": [{"line": n, "reason": r, "text": t} for n, r, t in self.examples],
        }


class LogReader:
    """Iterate the frames of a log once; :attr:`report` is complete when the iteration ends."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        self.report = ReadReport(self.path)
        if self.path != "-":  # a pipe is read from stdin ('-'): a FIFO or a device by name would block or never end
            check_regular(self.path, "log")

    def __iter__(self) -> Iterator[LogFrame]:
        return itertools.chain.from_iterable(self.frame_chunks())

    def frame_chunks(self) -> Iterator[list[LogFrame]]:
        """The frames in lists of many (a chunk of a candump log at a time): a loop over lists costs less per
        frame than one over a generator."""
        if self.is_candump:
            return self._candump_chunks()
        frames = (frame for _, frame in self._python_can())
        return iter(lambda: list(itertools.islice(frames, CHUNK_FRAMES)), [])

    @property
    def compressed(self) -> bool:
        return self.path.lower().endswith(".gz")

    @property
    def suffix(self) -> str:
        """The format's suffix (the one before ``.gz`` for a compressed log), lower case."""
        return Path(self.path[:-3] if self.compressed else self.path).suffix.lower()

    @property
    def is_candump(self) -> bool:
        return self.suffix not in PYTHON_CAN_SUFFIXES

    def lines(self) -> Iterator[tuple[str, LogFrame]]:
        """(line as read, frame) pairs; for python-can formats the line is the frame in candump form."""
        return self._candump(with_text=True) if self.is_candump else self._python_can()

    def _candump(self, with_text: bool) -> Iterator[Any]:
        """(line, frame) pairs, or frames, of a candump log: plain data frame lines read by compiled code a
        chunk at a time (:func:`canhil._tracecore.plain_frames`), any other line by :meth:`parse`."""
        if not with_text:
            yield from itertools.chain.from_iterable(self._candump_chunks())
            return
        for first, text, frames in self._candump_chunks(with_lines=True):
            lines = split_lines(text)
            for frame in frames:
                yield lines[frame.line - first], frame

    def _candump_chunks(self, with_lines: bool = False) -> Iterator[Any]:
        """The frames of each chunk of a candump log (with ``with_lines``: (first line, text, frames))."""
        parse = self.parse
        for first, text, _ in self.text_chunks():
            frames = plain_frames(text, first, LogFrame)
            lines = None
            for k, item in enumerate(frames):
                if item.__class__ is int:  # not a plain line: its number
                    if lines is None:
                        lines = split_lines(text)
                    frames[k] = parse(item, lines[item - first])
            if lines is not None:
                frames = [f for f in frames if f is not None]
            self.report.frames += len(frames)
            yield (first, text, frames) if with_lines else frames

    def parse(self, number: int, line: str) -> LogFrame | None:
        """The frame of one candump line, or None after counting it as bad (blank lines are ignored)."""
        try:
            return parse_line(line, number)
        except BadLine as exc:
            if line.strip():
                self.report.add_bad(number, str(exc), line)
            return None

    def text_chunks(self) -> Iterator[tuple[int, str, int]]:
        """(number of the first line, text, number of lines) of a candump log, whole lines of about
        :data:`CHUNK_CHARS` of text at a time (the last line of the log may lack its line end).

        Counts the lines and notices a cut last line. Whoever parses the lines counts frames
        (``report.frames``); :meth:`parse` counts bad lines. Chunks of text rather than single lines because
        the per-line cost of a generator (or of a string per line) is a good part of decoding a log; a chunk
        keeps the memory bounded.
        """
        report = self.report
        text = {"encoding": "ascii", "errors": "replace", "newline": "\n"}  # lines end at "\n" only
        try:
            if self.path == "-":
                stream = io.TextIOWrapper(sys.stdin.buffer, **text)
            elif self.compressed:
                stream = gzip.open(self.path, "rt", **text)  # noqa: SIM115 - closed below
            else:
                stream = open(self.path, **text)  # noqa: SIM115 - closed below
        except OSError as exc:
            raise FileAccessError(f"cannot read log {self.path}: {exc.strerror or exc}") from None
        number = 0
        rest = ""  # the start of a line that the last read cut
        try:
            while block := stream.read(CHUNK_CHARS):
                block = rest + block if rest else block
                cut = block.rfind("\n") + 1
                rest = block[cut:]
                if cut:
                    lines = block.count("\n", 0, cut)
                    yield number + 1, block[:cut] if rest else block, lines
                    number += lines
            if rest:
                number += 1
                report.truncated = True
                report.truncated_detail = f"line {number} has no end of line (the writer may have been stopped)"
                yield number, rest, 1
        except (OSError, EOFError) as exc:  # also gzip's bad or cut data
            report.truncated = True
            report.truncated_detail = f"reading stopped after line {number}: {_one_line(exc)}"
        finally:
            report.lines = number
            if self.path == "-":
                stream.detach()
            else:
                stream.close()

    def _python_can(self) -> Iterator[tuple[str, LogFrame]]:
        import can

        report = self.report
        number = 0
        try:
            reader = can.LogReader(self.path)
        except Exception as exc:  # noqa: BLE001 - python-can raises anything from a bad file header
            raise InputError(f"{self.path}: python-can cannot open this log: {_one_line(exc)}") from None
        try:
            with reader:
                for msg in reader:
                    number += 1
                    frame = _from_message(number, msg)
                    problem = _message_problem(frame)
                    if problem:
                        report.add_bad(number, problem, candump_line(frame).rstrip("\n"))
                        continue
                    yield candump_line(frame), frame
        except Exception as exc:  # noqa: BLE001 - a corrupt file stops python-can's reader mid-way
            report.truncated = True
            report.truncated_detail = f"python-can stopped after message {number}: {_one_line(exc)}"
        finally:
            report.lines, report.frames = number, number - report.bad
            if not report.truncated:
                self._check_complete(reader)

    def _check_complete(self, reader: Any) -> None:
        """python-can ends quietly at a cut: compare with the size a BLF header declares, or the last byte of
        an ``.asc`` (which always ends with a line end)."""
        size = os.path.getsize(self.path)
        declared = getattr(reader, "file_size", None)
        if isinstance(declared, int) and declared > size:
            self.report.truncated = True
            self.report.truncated_detail = f"the file has {size} bytes, its header declares {declared}"
        elif declared is None and size and self.suffix == ".asc" and not self.compressed:
            with open(self.path, "rb") as f:
                f.seek(-1, os.SEEK_END)
                if f.read(1) not in (b"\n", b"\r"):
                    self.report.truncated = True
                    self.report.truncated_detail = "the last line has no end of line"


def split_lines(text: str) -> list[str]:
    """The lines of a chunk of text with their line ends (``"\\n"`` only: not ``str.splitlines``' others)."""
    lines = text.split("\n")
    last = lines.pop()
    out = [line + "\n" for line in lines]
    if last:
        out.append(last)
    return out


def _one_line(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text[:120]


def _message_problem(frame: LogFrame) -> str:
    """Why a message a python-can reader returned cannot have been on a CAN bus ('' when it can): the readers
    take whatever a file holds, candump's grammar would not."""
    if not frame.extended and not frame.error and frame.can_id > 0x7FF:
        return f"identifier 0x{frame.can_id:X} does not fit a standard frame's 11 bits"
    if frame.fd_flags is None and len(frame.data) > 8:
        return f"a classical frame carries at most 8 data bytes, got {len(frame.data)}"
    if frame.fd_flags is not None and len(frame.data) not in FD_LENGTHS:
        return f"a CAN FD frame cannot carry {len(frame.data)} data bytes"
    return ""


def _from_message(number: int, msg: Any) -> LogFrame:
    """A python-can message as candump would have logged it: the length from the data, a raw DLC 9..15 kept
    only on 8 data bytes of a classical frame (``_9``..``_F``), error frames with their 8 data bytes."""
    data = bytes(msg.data)
    channel = "can0" if msg.channel is None or msg.channel == "" else str(msg.channel).replace(" ", "_")
    if msg.is_error_frame:
        return _new(LogFrame, (number, float(msg.timestamp), channel, msg.arbitration_id & CAN_EFF_MASK, False,
                               data.ljust(CAN_ERR_DLC, b"\0")[:CAN_ERR_DLC], False, True, None, None, None))
    fd_flags = dlc = None
    if msg.is_fd:
        fd_flags = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
    elif msg.is_remote_frame:
        data, dlc = b"", msg.dlc if 0 <= msg.dlc <= 15 else None
    elif len(data) == 8 and 9 <= msg.dlc <= 15:
        dlc = msg.dlc
    return _new(LogFrame, (number, float(msg.timestamp), channel, msg.arbitration_id & CAN_EFF_MASK,
                           bool(msg.is_extended_id), data, bool(msg.is_remote_frame), False, fd_flags, dlc, None))
