"""Loading the bus description (a DBC) with one-line errors instead of cantools' exceptions."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import TYPE_CHECKING

from canhil.cache import cached
from canhil.errors import ParseError
from canhil.files import read_text

if TYPE_CHECKING:
    import cantools.database

_SNIPPET = 60


def default_dbc_path() -> Path:
    """The packaged ``canhil/data/canhil.dbc`` when installed from a wheel, else the repository's ``dbc/``.

    Found next to this file rather than through ``importlib.resources`` (whose readers import ``zipfile``,
    for zipped installs, which a package with a compiled extension never has)."""
    here = Path(__file__).resolve().parents[1]
    packaged = here / "data" / "canhil.dbc"
    if packaged.is_file():
        return packaged
    return here.parents[1] / "dbc" / "canhil.dbc"


OTHER_FORMATS = {".arxml": "arxml", ".kcd": "kcd", ".sym": "sym"}
_CP1252 = ("dbc", "sym")  # cantools' encoding of these formats; utf-8 for the others
_REASON_CHARS = 1000  # a reason quoting a name a whole line long is still one readable line


def database_format(path: Path) -> str:
    """The database format of ``path`` by its suffix, as cantools chooses it; anything else is read as a DBC
    (cantools would refuse ``net.txt`` as format 'txt')."""
    return OTHER_FORMATS.get(path.suffix.lower(), "dbc")


def read_database_text(path: Path, fmt: str) -> str:
    """The file's text as cantools' ``load_file`` reads it: cp1252 for DBC and SYM, else UTF-8, and a byte the
    encoding does not define read as U+FFFD (cantools opens the file with ``errors='replace'``), so that a file
    cantools loads is not refused here for one odd byte in a comment."""
    return read_text(path, f"{fmt.upper()} file", encoding="cp1252" if fmt in _CP1252 else "utf-8",
                     errors="replace")


def load_database(path: str | os.PathLike[str] | None = None, *, strict: bool = True) -> cantools.database.Database:
    """Load a DBC (or an ARXML, KCD or SYM file, by suffix) strictly: overlapping or oversized signals are
    errors; ``strict=False`` skips those checks, as ``cantools decode --no-strict`` does.

    Missing, unreadable or not a regular file → :class:`FileAccessError`; bad content → :class:`ParseError`
    naming the file and cantools' whole reason, or for syntax errors the line and column its parser reports.
    """
    import cantools  # heavy: imported only when a database is needed

    path = Path(path) if path is not None else default_dbc_path()
    fmt = database_format(path)
    text = read_database_text(path, fmt)

    def parse() -> cantools.database.Database:
        try:
            return cantools.database.load_string(text, database_format=fmt, strict=strict)
        except cantools.database.Error as exc:
            raise _parse_error(path, fmt, exc) from None

    # Parsing is most of a short command's start-up, and depends only on the text and the options.
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()
    return cached("database", (digest, fmt, strict, cantools.__version__), parse)


def _parse_error(path: Path, fmt: str, exc: Exception) -> ParseError:
    """cantools wraps each format's parser error (the DBC one knows line and column) in a format-guessing
    error: the format's own error is the reason, given whole on one line (its message names the message and
    the signal of a consistency error)."""
    inner = getattr(exc, f"e_{fmt}", None) or exc
    line = getattr(inner, "line", None)
    column = getattr(inner, "column", None)
    if line is not None:
        text = getattr(inner, "text", "") or ""
        offset = getattr(inner, "offset", None)
        snippet = text[offset : offset + _SNIPPET] if isinstance(offset, int) else ""
        near = _printable(snippet.split("\n", 1)[0])
        message = f"invalid {fmt.upper()} syntax at column {column}" + (f" near {near!r}" if near else "")
        return ParseError(message, path=path, line=line)
    return ParseError(_printable(str(inner)) or type(inner).__name__, path=path)


def _printable(text: str) -> str:
    """``text`` on one line: its lines joined, what is not printable as ``?``, at most :data:`_REASON_CHARS`."""
    line = " ".join(part.strip() for part in text.splitlines() if part.strip())
    line = "".join(ch if ch.isprintable() else "?" for ch in line)
    return line if len(line) <= _REASON_CHARS else line[: _REASON_CHARS - 1] + "…"
