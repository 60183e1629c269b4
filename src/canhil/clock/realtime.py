"""What Linux lets a real-time ECU process have: a SCHED_FIFO priority, locked memory, one CPU of its own.

A HIL bench runs its ECUs at a real-time priority, so that no ordinary process delays an event; with its memory
locked, so that no page fault does; and pinned to one CPU, so that the scheduler does not migrate it between
events. Each needs a privilege (CAP_SYS_NICE or an RLIMIT_RTPRIO, CAP_IPC_LOCK or a large enough
RLIMIT_MEMLOCK) that a container or an ordinary user may not have: what cannot be set is reported in one line,
and the run goes on without it.

The scheduling policy and the affinity are per thread on Linux, so :func:`realtime_mode` is entered by the
thread that runs the ECU (the main thread of an ECU process), and left again when the run ends. Python has no
``mlockall``; it is called from the C library through ctypes.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from canhil.errors import InputError

DEFAULT_PRIORITY = 50  # the middle of SCHED_FIFO's 1..99, below the kernel's own threaded interrupts
_MCL_CURRENT, _MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux


@dataclass(frozen=True)
class RealtimeSettings:
    """What :func:`enter_realtime` set and what the system refused (each with the reason)."""

    applied: tuple[str, ...]
    refused: tuple[str, ...]

    def message(self) -> str:
        """One line for the ECU's log."""
        text = "real-time: " + (", ".join(self.applied) if self.applied else "nothing set")
        if self.refused:
            text += "; not permitted here, running without: " + "; ".join(self.refused)
        return text

    def to_dict(self) -> dict[str, list[str]]:
        return {"applied": list(self.applied), "refused": list(self.refused)}

    @property
    def fifo(self) -> bool:
        """The thread runs with a SCHED_FIFO priority."""
        return any(a.startswith("SCHED_FIFO") for a in self.applied)


def rt_throttled() -> bool:
    """Whether the kernel stops real-time threads that used up their share of each period
    (``/proc/sys/kernel/sched_rt_runtime_us``; -1 means never; unreadable: assume it does, the default)."""
    try:
        with open("/proc/sys/kernel/sched_rt_runtime_us", encoding="ascii") as f:
            return int(f.read().strip()) >= 0
    except (OSError, ValueError):
        return True


def default_cpu(role: str) -> int:
    """The CPU an ECU pins itself to: the vehicle (which owns the bus timing) the last allowed CPU, the
    controller the one before it, so that the two processes of ``canhil run`` do not share a CPU."""
    allowed = sorted(os.sched_getaffinity(0))
    return allowed[-2] if role == "controller" and len(allowed) > 1 else allowed[-1]


def enter_realtime(priority: int = DEFAULT_PRIORITY, cpu: int | None = None) -> RealtimeSettings:
    """Set SCHED_FIFO ``priority``, lock all memory, pin the calling thread to ``cpu`` (None: do not pin)."""
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not (isinstance(priority, int) and low <= priority <= high):
        raise InputError(f"real-time priority must be {low}..{high}, got {priority!r}")
    if cpu is not None and cpu not in os.sched_getaffinity(0):
        raise InputError(f"CPU {cpu} is not one this process may run on ({sorted(os.sched_getaffinity(0))})")
    applied: list[str] = []
    refused: list[str] = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        applied.append(f"SCHED_FIFO priority {priority}")
    except OSError as exc:
        refused.append(f"SCHED_FIFO priority {priority} ({exc.strerror or exc})")
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
        applied.append("memory locked")
    else:
        refused.append(f"memory lock ({os.strerror(ctypes.get_errno())})")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            applied.append(f"CPU {cpu}")
        except OSError as exc:
            refused.append(f"CPU {cpu} ({exc.strerror or exc})")
    return RealtimeSettings(tuple(applied), tuple(refused))


@contextmanager
def realtime_mode(priority: int = DEFAULT_PRIORITY, cpu: int | None = None) -> Iterator[RealtimeSettings]:
    """:func:`enter_realtime` for the duration of a block; afterwards the thread's scheduling policy, priority
    and CPUs are what they were and memory is unlocked."""
    policy, param, cpus = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    settings = enter_realtime(priority, cpu)
    try:
        yield settings
    finally:
        if "memory locked" in settings.applied:
            ctypes.CDLL(None, use_errno=True).munlockall()
        try:
            os.sched_setscheduler(0, policy, param)
            os.sched_setaffinity(0, cpus)
        except OSError:
            pass  # set by this thread a moment ago, so permitted; nothing sensible to do if not
