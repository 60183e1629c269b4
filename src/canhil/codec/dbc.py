"""Loading the bus description (a DBC) with one-line errors instead of cantools' exceptions."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import TYPE_CHECKING

from canhil.cache import cached
from canhil.errors import FileAccessError, ParseError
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


def load_database(path: str | os.PathLike[str] | None = None, *, strict: bool = True) -> cantools.database.Database:
    """Load a DBC (or an ARXML, KCD or SYM file, by suffix) strictly: overlapping or oversized signals are
    errors; ``strict=False`` skips those checks, as ``cantools decode --no-strict`` does.

    Missing or unreadable file → :class:`FileAccessError`; bad content → :class:`ParseError` naming the file
    and, for syntax errors, the line and column cantools' parser reports.
    """
    import cantools  # heavy: imported only when a database is needed

    path = Path(path) if path is not None else default_dbc_path()
    fmt = OTHER_FORMATS.get(path.suffix.lower(), "dbc")
    # cantools' own encodings; any other suffix is read as a DBC (cantools would refuse net.txt as 'txt')
    text = read_text(path, f"{fmt.upper()} file", encoding="cp1252" if fmt == "dbc" else "utf-8")

    def parse() -> cantools.database.Database:
        try:
            if fmt == "dbc":
                return cantools.database.load_string(text, database_format="dbc", strict=strict)
            return cantools.database.load_file(path, database_format=fmt, strict=strict)
        except OSError as exc:
            raise FileAccessError(f"cannot read {fmt.upper()} file {path}: {exc.strerror or exc}") from None
        except cantools.database.Error as exc:
            raise _parse_error(path, exc) from None

    # Parsing is most of a short command's start-up, and depends only on the text and the options.
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()
    return cached("database", (digest, fmt, strict, cantools.__version__), parse)


def _parse_error(path: Path, exc: Exception) -> ParseError:
    """cantools wraps the DBC parser's error (which knows line and column) in a format-guessing error."""
    inner = getattr(exc, "e_dbc", None) or exc
    line = getattr(inner, "line", None)
    column = getattr(inner, "column", None)
    if line is not None:
        text = getattr(inner, "text", "") or ""
        offset = getattr(inner, "offset", None)
        near = _printable(text[offset : offset + _SNIPPET]) if isinstance(offset, int) else ""
        message = f"invalid DBC syntax at column {column}" + (f" near {near!r}" if near else "")
        return ParseError(message, path=path, line=line)
    return ParseError(_printable(str(inner)), path=path)


def _printable(text: str) -> str:
    line = text.splitlines()[0] if text.strip() else ""
    return "".join(ch if ch.isprintable() else "?" for ch in line)[:_SNIPPET]
