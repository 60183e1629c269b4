"""The guest runs of the vcan0 test modules, and the pool that starts them ahead of their tests.

A module's tests read what one guest script left in its output folder. Under QEMU's software emulation most of such
a run is the guest waiting on the wall clock (the ECUs run ten or twenty times slower than real time) or starting
Pythons, so three guests run at once: while one module's tests wait for their guest, the next modules' guests are
already running (with three, the ECUs' lateness stayed below 50 ms against their 1 s bound). Each guest has a vcan0
of its own; on a host with a real vcan0 the scripts share it, and run one at a time.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any


class Guest:
    """One module's guest run: ``prepare(out)`` writes what the script needs into ``out`` and returns it."""

    def __init__(self, name: str, prepare: Callable[[Path], str], timeout_s: float) -> None:
        self.name, self.prepare, self.timeout_s = name, prepare, timeout_s


class GuestPool:
    """Runs guests through ``run`` (the ``vcan_vm`` fixture), ``concurrent`` at a time, each started when its
    module's tests ask for it or when the module before it in ``order`` does."""

    def __init__(self, run: Callable[..., Any], mktemp: Callable[[str], Path], order: list[Guest],
                 concurrent: int) -> None:
        self._run, self._mktemp, self._order, self._concurrent = run, mktemp, order, concurrent
        self._pool = ThreadPoolExecutor(max_workers=concurrent, thread_name_prefix="vcan-guest")
        self._started: dict[str, tuple[Path, Future]] = {}

    def _start(self, guest: Guest) -> None:
        if guest.name in self._started:
            return
        out = self._mktemp(guest.name)
        script = guest.prepare(out)
        self._started[guest.name] = (out, self._pool.submit(self._run, script, timeout_s=guest.timeout_s,
                                                            out_dir=out))

    def result(self, guest: Guest) -> Path:
        """The output folder of ``guest``'s run, once it has ended (its script exited 0)."""
        self._start(guest)
        names = [g.name for g in self._order]
        if guest.name in names:
            i = names.index(guest.name)
            for ahead in self._order[i + 1:i + self._concurrent]:
                self._start(ahead)
        out, future = self._started[guest.name]
        result = future.result()
        assert result.rc == 0, f"rc {result.rc}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}"
        return out

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
