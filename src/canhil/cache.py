"""An on-disk cache of derived data (a parsed DBC), keyed by a hash of everything the data is derived from.

A short command (``canhil sim``, ``bus``, ``trace``) spent much of its start-up parsing the DBC with cantools.
The result depends only on the file's bytes, the options and the versions of cantools and canhil, so it is kept
in the user's cache directory: ``$CANHIL_CACHE_DIR`` if set (empty: no cache), else ``$XDG_CACHE_HOME/canhil``
or ``~/.cache/canhil``.

Safe by construction: an entry is written to a temporary file in the cache directory and renamed into place
(atomic on POSIX), so concurrent writers race harmlessly and a reader never sees half a file; an entry that
cannot be read back (truncated, corrupt, written by another version) is rebuilt and replaced; a cache directory
that cannot be created or written only means no cache for that run. Entries are pickles (compiled generated code:
marshal data of this Python's bytecode version) and are only ever read from the user's own cache directory.
"""

from __future__ import annotations

import functools
import hashlib
import marshal
import os
import pickle
import sys
from collections.abc import Callable
from pathlib import Path
from types import CodeType
from typing import TypeVar

import canhil

T = TypeVar("T")
FORMAT = 1  # bump when what is cached changes shape


def cache_dir() -> Path | None:
    """Where entries live; None when the cache is turned off (``CANHIL_CACHE_DIR=``)."""
    configured = os.environ.get("CANHIL_CACHE_DIR")
    if configured is not None:
        return Path(configured) if configured else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "canhil"


@functools.cache
def source_digest(*subpackages: str) -> str:
    """A hash of the source files of these canhil subpackages (e.g. ``"control"``), for an entry that their
    code computes: editing that code must not let an old result stand.

    Each file counts by its path, size and modification time (ns), not its bytes: that is what Python itself
    checks to decide whether a module's bytecode is still its source's, i.e. which code runs, and reading and
    hashing the sources was about 2 ms of every ``canhil sim`` start. Worked out once per process (a start
    asks for ``"bus"`` twice: its presets and its response times), as the code that runs does not change."""
    root = os.path.dirname(canhil.__file__)
    h = hashlib.sha256()
    for sub in subpackages:
        for folder, _, names in sorted(os.walk(os.path.join(root, sub))):  # os, not pathlib: a third of the cost
            for name in sorted(n for n in names if n.endswith(".py")):
                st = os.stat(os.path.join(folder, name))
                where = os.path.relpath(os.path.join(folder, name), root).replace(os.sep, "/")
                h.update(f"{where}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def entry_path(kind: str, *key: object, suffix: str = ".pickle") -> Path | None:
    """The file of the entry for ``key`` (anything with a stable ``repr``: bytes, strings, numbers)."""
    folder = cache_dir()
    if folder is None:
        return None
    digest = hashlib.sha256(repr((FORMAT, canhil.__version__, kind, key)).encode()).hexdigest()
    return folder / f"{kind}-{digest[:32]}{suffix}"


def cached(kind: str, key: tuple[object, ...], build: Callable[[], T]) -> T:
    """The cached value for ``key``, or ``build()``'s, which is then stored for the next caller."""
    path = entry_path(kind, *key)
    if path is not None:
        try:
            with open(path, "rb") as f:
                return pickle.load(f)
        except Exception:  # noqa: BLE001 - a missing or unreadable entry (truncated, corrupt, stale) is rebuilt
            pass
    value = build()
    if path is not None:
        _store(path, value)
    return value


def compiled_code(source: str, filename: str) -> CodeType:
    """``compile(source, filename, "exec")``, kept by its source: the codecs generated for a DBC are the same
    source on every start, and compiling them was a few per cent of a ``canhil sim``. Keyed by this Python's
    bytecode version as well, since that is what marshal data hold."""
    path = entry_path("code", sys.implementation.cache_tag, filename, source, suffix=".marshal")
    if path is not None:
        try:
            with open(path, "rb") as f:
                code = marshal.load(f)
            if type(code) is CodeType:
                return code
        except Exception:  # noqa: BLE001 - missing, truncated or corrupt: compiled again and replaced
            pass
    code = compile(source, filename, "exec")
    if path is not None:
        _store(path, code, marshal.dumps)
    return code


def _store(path: Path, value: object, dumps: Callable[[object], bytes] | None = None) -> None:
    """Write ``value`` (a pickle, or what ``dumps`` makes of it) atomically to ``path``."""
    import tempfile  # here, not at the top: a start whose entries are all cached stores nothing

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    except OSError:
        return  # no cache this time
    try:
        with os.fdopen(fd, "wb") as f:
            if dumps is None:
                pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
            else:
                f.write(dumps(value))
        os.replace(tmp, path)
    except Exception:  # noqa: BLE001 - a value that cannot be stored (disk full, unpicklable) is just not cached
        try:
            os.unlink(tmp)
        except OSError:
            pass
