"""Every file canhil reads or writes goes through here, so that every failure is one line naming the file.

Reading: a missing file, a folder, no permission, bytes that are not text in the expected encoding, JSON or
TOML that does not parse: each becomes a :class:`FileAccessError` or :class:`ParseError` with the file's role
("controller file", "presets file") and path. Writing: :func:`check_writable` tells before the work starts
whether an output can be created, and :func:`write_text` writes through a temporary file next to the target
that is removed on every path (a full disk, an interrupt), so a failed write leaves neither a half-written
output nor a stray ``.tmp``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from canhil.errors import FileAccessError, ParseError

PathLike = str | os.PathLike[str]


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


def read_text(path: PathLike, what: str, *, encoding: str = "utf-8") -> str:
    """The whole file as text; ``what`` names its role in the messages ("DBC file", "controller file")."""
    path = Path(path)
    if path.is_dir():
        raise FileAccessError(f"{what} {path} is a directory")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FileAccessError(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise FileAccessError(f"cannot read {what} {path}: {_reason(exc)}") from None
    try:
        return data.decode(encoding)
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
