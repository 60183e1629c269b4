"""candump ``-L`` log files: ``(1436509052.249713) can0 044#2A366C2BBA``, one frame per line."""

from __future__ import annotations

import os
from typing import Any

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
