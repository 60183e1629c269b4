"""Writing the wire as a log: candump ``-L`` text by default, any other format python-can writes by suffix.

:class:`CandumpWriter` has python-can's listener interface (so a ``can.Notifier`` can feed it like python-can's
own writers) and also takes canhil's frames directly (:meth:`CandumpWriter.write`); :func:`open_writer` picks it
or python-can's writer for ``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.db``, ``.mf4``. Its lines come from
:mod:`canhil.bus.candump`, the grammar every reader of canhil reads back.

python-can is imported only to write one of its formats: its import costs about 0.1 s, and the candump
writer of ``canhil sim --trace`` does not need it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canhil.bus.candump import CAN_ERR_BUSERROR, CAN_ERR_DLC, CAN_ERR_PROT, format_frame
from canhil.errors import FileAccessError, InputError

if TYPE_CHECKING:
    import can

PYTHON_CAN_SUFFIXES = (".asc", ".blf", ".csv", ".trc", ".db", ".mf4")
DEFAULT_ERROR_CLASSES = CAN_ERR_PROT | CAN_ERR_BUSERROR  # what Linux reports for a bus error


def frame_text(frame: Any) -> str:
    """The candump text of a frame: its own ``candump()`` if it has one (``canhil.bus.frame.Frame``)."""
    if hasattr(frame, "candump"):
        return frame.candump()
    return format_frame(frame.can_id, bytes(frame.data), extended=frame.extended, remote=frame.remote,
                        dlc=getattr(frame, "dlc", None))


def message_text(msg: can.Message) -> str:
    """The candump text of a python-can message (error frames keep their class bits, remote frames their DLC)."""
    data = bytes(msg.data)
    if msg.is_error_frame:
        return format_frame(msg.arbitration_id & 0x1FFFFFFF, data.ljust(CAN_ERR_DLC, b"\0")[:CAN_ERR_DLC],
                            error=True)
    fd_flags = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0) if msg.is_fd else None
    dlc = msg.dlc if msg.is_remote_frame or msg.dlc != len(data) else None
    return format_frame(msg.arbitration_id, b"" if msg.is_remote_frame else data, extended=msg.is_extended_id,
                        remote=msg.is_remote_frame, dlc=dlc, fd_flags=fd_flags)


class CandumpWriter:
    """Writes candump ``-L`` lines, readable unchanged by canplayer, log2asc, python-can and cantools.

    A context manager and a python-can listener (``on_message_received``, called with the message, ``stop``)
    like python-can's ``MessageWriter``, without deriving from it (see the module's docstring).

    Lines are buffered and written out every ``flush_lines`` lines or when the timestamps have advanced
    ``flush_interval_s`` since the last write-out, whichever comes first, so a killed writer loses at most
    that much; ``flush()`` (called by the ECU on shutdown) and ``close()`` write out the rest.
    """

    def __init__(self, file: str | os.PathLike[str], channel: str = "can0", *,
                 flush_interval_s: float = 0.1, flush_lines: int = 100) -> None:
        if not channel or any(ch.isspace() for ch in channel):
            raise InputError(f"candump channel name must be one word, got {channel!r}")
        self.path = os.fspath(file)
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

    def write_error(self, timestamp_s: float, data: bytes = bytes(CAN_ERR_DLC),
                    class_bits: int = DEFAULT_ERROR_CLASSES) -> None:
        """An error frame as candump logs it: ID ``20000000 | class bits`` (8 hex digits), 8 data bytes.

        The default classes are what Linux reports for a bus error (protocol violation); python-can's reader
        recognises an error frame only when ``CAN_ERR_BUSERROR`` is among them.
        """
        if len(data) != CAN_ERR_DLC:
            raise InputError(f"error frame data must be 8 bytes, got {len(data)}")
        self._write_line(timestamp_s, format_frame(class_bits & 0x1FFFFFFF, bytes(data), error=True))

    def on_message_received(self, msg: can.Message) -> None:
        """python-can's ``Listener`` interface: the message at its own timestamp."""
        self._write_line(msg.timestamp, message_text(msg))

    __call__ = on_message_received

    def __enter__(self) -> CandumpWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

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

    def stop(self) -> None:
        """python-can's name for :meth:`close`."""
        self.close()


class PythonCanWriter:
    """canhil's writer interface (``write``, ``write_error``, ``flush``, ``close``) over python-can's writer
    for the file's suffix, so ``--trace run.blf`` writes a BLF file."""

    def __init__(self, path: str | os.PathLike[str], channel: str = "can0") -> None:
        self.path = os.fspath(path)
        self.channel = channel
        self.lines = 0
        import can  # only for python-can's formats (see the module's docstring)

        self._message = can.Message
        try:
            self._writer = _asc_writer(self.path) if Path(self.path).suffix.lower() == ".asc" else \
                can.Logger(self.path)
        except (OSError, ValueError) as exc:
            raise FileAccessError(f"cannot write trace {self.path}: {exc}") from None

    def write(self, timestamp_s: float, frame: Any) -> None:
        self._put(self._message(timestamp=timestamp_s, arbitration_id=frame.can_id, is_extended_id=frame.extended,
                              is_remote_frame=frame.remote, dlc=getattr(frame, "dlc", None),
                              data=None if frame.remote else bytes(frame.data), channel=self.channel))

    def write_error(self, timestamp_s: float, data: bytes = bytes(CAN_ERR_DLC),
                    class_bits: int = DEFAULT_ERROR_CLASSES) -> None:
        self._put(self._message(timestamp=timestamp_s, arbitration_id=class_bits, is_error_frame=True,
                              is_extended_id=False, data=bytes(data), channel=self.channel))

    def _put(self, msg: can.Message) -> None:
        self._writer.on_message_received(msg)
        self.lines += 1

    def flush(self) -> None:
        flush = getattr(self._writer, "flush", None)
        if flush is not None:
            flush()

    def close(self) -> None:
        self._writer.stop()


def _asc_writer(path: str) -> Any:
    """python-can's ASC writer with the measurement starting at time 0, the start of the emulation.

    python-can starts an ASC measurement at the first frame and subtracts that frame's timestamp from every
    line ("the measurement starts with the timestamp of the first registered message"), so a trace read back
    would hold every emulated end of frame moved by the first one's. Here the trigger block and its "Start of
    measurement" come first, at time 0, and every line keeps its emulated time. (A class made on first use:
    python-can is imported only to write its formats.)"""
    import datetime

    import can

    class EmulatedTimeAscWriter(can.ASCWriter):
        def log_event(self, message: str, timestamp: float | None = None) -> None:
            if not self.header_written:  # self.started stays 0.0, python-can's value before the first event
                self.header_written = True
                start = datetime.datetime.fromtimestamp(0).strftime(self.FORMAT_DATE.format("000"))
                self.file.write(f"Begin Triggerblock {start}\n")
                super().log_event("Start of measurement", 0.0)
            super().log_event(message, timestamp)

    return EmulatedTimeAscWriter(path)


WireWriter = CandumpWriter | PythonCanWriter  # what writes the emulated wire, whatever the format


def open_writer(path: str | os.PathLike[str], channel: str = "can0") -> WireWriter:
    """A trace writer for ``path``: python-can's for its formats (by suffix), else candump ``-L``."""
    if Path(path).suffix.lower() in PYTHON_CAN_SUFFIXES:
        return PythonCanWriter(path, channel)
    return CandumpWriter(path, channel)
