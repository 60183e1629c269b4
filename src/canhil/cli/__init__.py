"""The ``canhil`` command: one module per subcommand in this package.

Each subcommand module defines ``COMMAND`` (its name), ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``, and may define ``DESCRIPTION`` and ``EPILOG`` (plain text: ``--help`` prints them as they
are); the module is named like its command. Modules are discovered here, so adding a
subcommand touches no shared file. Only the module of the command given is imported (all of them for the
top-level help), so a command loads what it uses and no more; the heavy third-party packages (cvxpy, scipy,
matplotlib, dask) are imported where they are used.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from canhil import __version__
from canhil.compiled import check_build
from canhil.errors import CanhilError
from canhil.pending import record_signals

# The command lines of real-time ECU processes, known before their modules are imported: a module sets
# EXIT_AT_ONCE = True when the whole command is one, or to the set of its actions that are (``attack run``)
ECU_COMMANDS = frozenset({("vehicle",), ("controller",), ("run",), ("attack", "run")})


def _is_ecu(argv: Sequence[str]) -> bool:
    return tuple(argv[:1]) in ECU_COMMANDS or tuple(argv[:2]) in ECU_COMMANDS


def _terminal_columns() -> int:
    """The terminal's width as :func:`shutil.get_terminal_size` gives it (``$COLUMNS``, else the terminal of
    stdout, else 80), without importing shutil: it imports zlib, bz2 and lzma (about 3 ms of every start)."""
    try:
        columns = int(os.environ["COLUMNS"])
    except (KeyError, ValueError):
        columns = 0
    if columns <= 0:
        try:
            columns = os.get_terminal_size(sys.__stdout__.fileno()).columns
        except (AttributeError, ValueError, OSError):
            columns = 0
    return columns or 80


class _Formatter(argparse.HelpFormatter):
    """argparse's help layout. argparse builds one for every ``add_argument`` (to check the argument) and asks
    shutil for the width each time; this one asks :func:`_terminal_columns`, the same width."""

    def __init__(self, prog: str, indent_increment: int = 2, max_help_position: int = 24,
                 width: int | None = None) -> None:
        super().__init__(prog, indent_increment, max_help_position,
                         _terminal_columns() - 2 if width is None else width)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2, and help laid out by :class:`_Formatter`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def _subcommand_modules(command: str | None = None) -> list:
    """The subcommand modules; only ``command``'s when that names one."""
    # the .py files beside this one (the package holds no subpackage): not pkgutil.iter_modules, whose import
    # and finder walk are about a millisecond of every start
    names = sorted(f.name[:-3] for f in os.scandir(os.path.dirname(__file__))
                   if f.name.endswith(".py") and not f.name.startswith("_"))
    if command in names:
        names = [command]
    mods = []
    for name in names:
        mod = importlib.import_module(f"{__name__}.{name}")
        if hasattr(mod, "COMMAND"):
            mods.append(mod)
    return mods


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or of ``command`` alone when it names one."""
    parser = _Parser(prog="canhil", description="CAN-bus hardware-in-the-loop emulator.")
    parser.add_argument("--version", action="version", version=f"canhil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for mod in _subcommand_modules(command):
        p = sub.add_parser(mod.COMMAND, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP),
                           epilog=getattr(mod, "EPILOG", None))
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _exit_at_once=getattr(mod, "EXIT_AT_ONCE", False) is True,
                       _no_teardown=getattr(mod, "NO_TEARDOWN", False))
    return parser


def entry() -> NoReturn:
    """The ``canhil`` program (console script and ``python -m canhil``).

    A real-time ECU process (its module sets ``EXIT_AT_ONCE``) must end within a second of SIGTERM. Once its
    summary is written and its output flushed, what is left is the interpreter's teardown of numpy, cantools
    and python-can: about 0.15 s of CPU, over a second of wall time on a loaded host. It has nothing left to
    close, so it skips that and exits at once. A command whose module sets ``NO_TEARDOWN`` (``canhil sim`` and
    ``canhil bus``, whose teardown is a few per cent of a run timed against real time) ends the same way, though
    it does not record signals while loading as an ECU does."""
    if _is_ecu(sys.argv[1:]):
        record_signals()  # a signal while the ECU's modules load stops its run as soon as it starts
    gc.disable()  # the command's modules make next to no garbage while they load: collecting then is wasted
    try:
        args = _parse(None)
    except KeyboardInterrupt:  # a signal while the modules are still being imported
        sys.exit(130)
    finally:
        gc.enable()
    status = _run(args)
    if getattr(args, "_exit_at_once", False) or getattr(args, "_no_teardown", False):
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(status)
    sys.exit(status)


def main(argv: Sequence[str] | None = None) -> int:
    return _run(_parse(argv))


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    argv = list(sys.argv[1:] if argv is None else argv)
    return build_parser(argv[0] if argv else None).parse_args(argv)


def _run(args: argparse.Namespace) -> int:
    if getattr(args, "_run", None) is None:
        build_parser().print_help(sys.stderr)
        return 2
    try:
        check_build()
        status = int(args._run(args) or 0)
        sys.stdout.flush()  # a full disk or a closed pipe shows here, not in the interpreter's exit
        return status
    except CanhilError as exc:
        print(f"canhil {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"canhil {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (| head): nothing more to say
        _discard_stdout()
        return 0
    except OSError as exc:  # writing the output failed (no space left on the device, an I/O error)
        _discard_stdout()
        where = f" {exc.filename}" if exc.filename else " output"
        print(f"canhil {args.command}: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return 1


def _discard_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush of what is left does not fail again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):  # not a real file (captured in tests): nothing to flush
        pass
