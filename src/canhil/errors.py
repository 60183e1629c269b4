"""One exception tree for the whole project.

Every error canhil raises on purpose derives from :class:`CanhilError` and also from the builtin it resembles,
so callers may catch either (as python-can does with ``CanTimeoutError(CanError, TimeoutError)``). The command
line prints a ``CanhilError`` as one line and exits non-zero; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class CanhilError(Exception):
    """Root of all deliberate canhil errors."""


class InputError(CanhilError, ValueError):
    """A value, option or argument given by the user is not acceptable (the message names it)."""


class ParseError(InputError):
    """A file's content cannot be read: a DBC, a log line, a controller file, a preset."""

    def __init__(self, message: str, *, path: object = None, line: int | None = None) -> None:
        where = ""
        if path is not None:
            where = f"{path}"
            if line is not None:
                where += f":{line}"
            where += ": "
        super().__init__(where + message)
        self.path = path
        self.line = line


class FileAccessError(CanhilError, OSError):
    """A file or folder cannot be opened, read or written."""


class BuildError(CanhilError, ImportError):
    """canhil's compiled code is missing or was built from other C sources than the ones beside it."""


class DesignError(CanhilError, RuntimeError):
    """A controller design is infeasible or its certificate does not hold."""


class BusError(CanhilError, RuntimeError):
    """The emulated bus cannot do what was asked (unschedulable set, no such node, ...)."""


class TransportError(CanhilError, OSError):
    """The python-can transport (interface or channel) cannot be opened or used."""


class EcuProcessError(CanhilError, ChildProcessError):
    """An ECU run as a process of its own failed (the message carries that ECU's own error)."""


class LatenessError(CanhilError, TimeoutError):
    """A real-time run fell further behind emulated time than its bound allows (the host cannot keep up)."""


class SilentBusError(CanhilError, TimeoutError):
    """What a node waits for never came on the bus (an attacker on a channel where the loop does not run)."""


class E2EError(CanhilError, ValueError):
    """A received frame fails its end-to-end protection (length, CRC, counter)."""


class NotBuiltError(CanhilError, NotImplementedError):
    """A feature that is named but not built; the CLI says so instead of pretending."""


class SecOCError(CanhilError, ValueError):
    """Secured communication cannot go on as configured (freshness counter exhausted, no key for a message)."""


class DutError(CanhilError, RuntimeError):
    """The device under test (a controller the user supplied) cannot be loaded or run as one; the message says
    why in one line, and ``user_traceback`` holds the user's own frames when their code raised."""

    def __init__(self, message: str, *, user_traceback: str | None = None) -> None:
        super().__init__(message)
        self.user_traceback = user_traceback


class FmuError(CanhilError, RuntimeError):
    """An FMU cannot be opened or run: not an FMU, no co-simulation, a variable missing, a call that failed."""


class ViewError(CanhilError, OSError):
    """The live view cannot be served (its address is taken or not this machine's, its server did not start)."""
