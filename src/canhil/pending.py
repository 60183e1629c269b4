"""A stop asked for before a real-time ECU can act on it: SIGINT/SIGTERM while its modules are still loading.

Python's default SIGINT raises KeyboardInterrupt wherever the interpreter happens to be; during the imports
that can land in a finaliser or a library's cleanup, which reports and drops it, and an ECU without a duration
then runs on for ever. So the ECU commands record the signal instead (:func:`record_signals`), and their run stops as
soon as its own handler is in place (:func:`signal_received`). A second signal interrupts at once.
"""

from __future__ import annotations

import signal
from types import FrameType

_received: int | None = None


def record_signals() -> None:
    """From now on SIGINT/SIGTERM are recorded, not raised (until the ECU installs its own handler)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _record)


def signal_received() -> int | None:
    """The signal recorded before the ECU's handler was in place, if any."""
    return _received


def _record(signum: int, frame: FrameType | None) -> None:
    global _received
    if _received is not None:
        raise KeyboardInterrupt  # asked twice: stop at once, whatever is loading
    _received = signum
