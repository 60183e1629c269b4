"""Whether canhil's compiled modules were built from the C sources beside them.

An editable install (the README's) runs the checkout itself: after a pull or an edit that changes a C file,
the Python beside it is new while the compiled module stays the old build until ``pip install -e .`` runs
again, and the two can disagree without an error (a decoder then prints wrong text). The build compiles each
source's SHA-256 into its module (setup.py); where the source is present, which it is not in a wheel, the
command line compares the two before it runs a command.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path
from types import ModuleType

from canhil.errors import BuildError

PACKAGE = Path(__file__).parent
MODULES = ("_core", "_tracecore")  # canhil.<name>, built from <name>.c


def stale(package: Path = PACKAGE, load: Callable[[str], ModuleType] = importlib.import_module) -> list[str]:
    """One line for each compiled module that is missing, or built from another source than the one beside it.

    A module file newer than its source was built from it (git writes a file it changes, so its time moves):
    two file times, and nothing imported, on a normal start. Only a source newer than its build is hashed."""
    problems = []
    for name in MODULES:
        source = package / f"{name}.c"
        try:
            source_time = source.stat().st_mtime_ns
        except FileNotFoundError:  # an installed wheel: built from the sources it was made from
            continue
        if any(_mtime(package / f"{name}{suffix}") >= source_time for suffix in EXTENSION_SUFFIXES):
            continue
        try:
            built = getattr(load(f"canhil.{name}"), "SOURCE_SHA256", "")
        except ImportError as exc:
            problems.append(f"canhil.{name} cannot be loaded ({exc})")
            continue
        import hashlib  # only here: loading it is a few per cent of a command's start-up

        if built != hashlib.sha256(source.read_bytes()).hexdigest():
            problems.append(f"canhil.{name} was built from another {source.name} than {source}")
    return problems


def _mtime(path: Path) -> int:
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return -1


_checked = False


def check_build() -> None:
    """Raise :class:`BuildError` if a compiled module does not match its source (once per process)."""
    global _checked
    if _checked:
        return
    problems = stale()
    if problems:
        raise BuildError("; ".join(problems) + ": run `pip install -e .` again to rebuild it")
    _checked = True
