"""Every file canhil reads or writes goes through here, so that every failure is one line naming the file.

Reading: a missing file, a folder, no permission, bytes that are not text in the expected encoding, JSON or
TOML that does not parse: each becomes a :class:`FileAccessError` or :class:`ParseError` with the file's role
("controller file", "presets file") and path. :func:`read_file` is the one place a file is opened for reading:
only a regular file is read (a FIFO would block the command until someone writes to it, ``/dev/zero`` never
ends), once, and only up to a size bound, so that a wrong path is an error naming what the path is rather than
a hang or a ``MemoryError``. Writing: :func:`check_writable` tells before the work starts
whether an output can be created, and :func:`write_text` writes through a temporary file next to the target
that is removed on every path (a full disk, an interrupt), so a failed write leaves neither a half-written
output nor a stray ``.tmp``.
"""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path
from typing import Any, NamedTuple

from canhil.errors import FileAccessError, ParseError

PathLike = str | os.PathLike[str]

MAX_FILE_BYTES = 256 << 20  # far above any real DBC, ARXML or controller file; cantools would need GBs beyond
_READ_BYTES = 1 << 20  # read in pieces: the size fstat reports may be out of date (a file being written)

# what a path that is not a regular file is, for the message
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class FileBytes(NamedTuple):
    """A file's content as read, and its permission bits (``st_mode & 0o7777``) when it was read."""

    data: bytes
    mode: int


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


def _kind(mode: int) -> str | None:
    """What a file of ``mode`` is, or None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} bytes"


def _not_regular(what: str, path: Path, kind: str) -> FileAccessError:
    return FileAccessError(f"{what} {path} is {kind}, not a regular file")


def check_regular(path: PathLike, what: str) -> os.stat_result:
    """Fail unless ``path`` is an existing regular file (or a link to one), without opening it: for readers
    that open the file themselves (a log read by python-can, streamed in chunks)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileAccessError(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise FileAccessError(f"cannot read {what} {path}: {_reason(exc)}") from None
    kind = _kind(st.st_mode)
    if kind is not None:
        raise _not_regular(what, path, kind)
    return st


def read_file(path: PathLike, what: str, *, limit: int = MAX_FILE_BYTES) -> FileBytes:
    """The bytes of a regular file of at most ``limit`` bytes, read once, and its permission bits.

    Opened without blocking and checked on the open descriptor (so the check is of the file that is read): a
    FIFO, a device, a socket or a folder is refused by what it is, a larger file by its size. The messages
    name the file's role (``what``) and path, never its content."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise FileAccessError(f"{what} {path} does not exist") from None
    except OSError as exc:
        try:  # a socket cannot be opened at all: say what it is
            kind = _kind(os.stat(path).st_mode)
        except OSError:
            kind = None
        if kind is not None:
            raise _not_regular(what, path, kind) from None
        raise FileAccessError(f"cannot read {what} {path}: {_reason(exc)}") from None
    try:
        st = os.fstat(fd)
        kind = _kind(st.st_mode)
        if kind is not None:
            raise _not_regular(what, path, kind)
        if st.st_size > limit:
            raise _too_big(what, path, limit, st.st_size)
        pieces, total = [], 0
        while piece := os.read(fd, min(_READ_BYTES, limit + 1 - total)):
            pieces.append(piece)
            total += len(piece)
            if total > limit:  # it grew while being read
                raise _too_big(what, path, limit, None)
        return FileBytes(b"".join(pieces), stat.S_IMODE(st.st_mode))
    except FileAccessError:
        raise
    except OSError as exc:
        raise FileAccessError(f"cannot read {what} {path}: {_reason(exc)}") from None
    finally:
        os.close(fd)


def _too_big(what: str, path: Path, limit: int, size: int | None) -> FileAccessError:
    actual = f"{_size(size)}, " if size is not None else ""
    return FileAccessError(f"{what} {path} is {actual}more than a {what} can be ({_size(limit)})")


def read_bytes(path: PathLike, what: str, *, limit: int = MAX_FILE_BYTES) -> bytes:
    """:func:`read_file`'s bytes."""
    return read_file(path, what, limit=limit).data


def read_text(path: PathLike, what: str, *, encoding: str = "utf-8", errors: str = "strict") -> str:
    """The whole file as text; ``what`` names its role in the messages ("DBC file", "controller file");
    ``errors="replace"`` reads bytes that are not ``encoding`` as U+FFFD instead of refusing the file."""
    path = Path(path)
    data = read_bytes(path, what)
    try:
        return data.decode(encoding, errors)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ParseError(f"not {encoding} text (byte 0x{data[exc.start]:02X})", path=path, line=line) from None


def read_json(path: PathLike, what: str) -> Any:
    text = read_text(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParseError(f"not valid JSON: {exc.msg}", path=path, line=exc.lineno) from None
    except RecursionError:
        raise ParseError("not valid JSON: nested too deeply", path=path) from None


def parse_toml(text: str, source: PathLike) -> dict[str, Any]:
    # tomllib is imported here, not at the top: it compiles a dozen regular expressions and imports datetime
    # (about 4 ms of every start), and a start reads TOML only with an option (--presets)
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib

    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParseError(f"not valid TOML: {exc}", path=source) from None
    except RecursionError:
        raise ParseError("not valid TOML: nested too deeply", path=source) from None


def read_toml(path: PathLike, what: str) -> dict[str, Any]:
    return parse_toml(read_text(path, what), path)


def check_writable(path: PathLike, what: str) -> Path:
    """Fail now, before any work, if ``path`` cannot be written: its folder is missing or not writable, or it
    is a folder itself."""
    path = Path(path)
    if path.is_dir():
        raise FileAccessError(f"cannot write {what} {path}: it is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise FileAccessError(f"cannot write {what} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise FileAccessError(f"cannot write {what} {path}: permission denied")
    return path


def write_text(path: PathLike, text: str, what: str) -> None:
    """Write ``text`` to ``path`` all or nothing: into a temporary file beside it, then renamed into place."""
    import tempfile  # here, not at the top: most starts write no file, and tempfile imports shutil

    path = check_writable(path, what)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent if str(path.parent) else ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            out.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        raise FileAccessError(f"cannot write {what} {path}: {_reason(exc)}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
