"""What Linux lets a real-time ECU process have: a SCHED_FIFO priority, locked memory, one CPU of its own, and
CPUs that wake at once.

A HIL bench runs its ECUs at a real-time priority, so that no ordinary process delays an event; with its memory
locked, so that no page fault does; pinned to one CPU, so that the scheduler does not migrate it between
events; and with a PM QoS request for a CPU wake-up latency of zero (``/dev/cpu_dma_latency``, as cyclictest
does), so that an idle CPU polls instead of entering an idle state it must first leave when the ECU's timer
fires (on a virtual machine that halts an idle virtual CPU it lowered the p99 emission error by a third or
more). Each needs a privilege (CAP_SYS_NICE or an RLIMIT_RTPRIO, CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK,
write access to the PM QoS device, normally root's) that a container or an ordinary user may not have: what
cannot be set is reported in one line, and the run goes on without it.

The scheduling policy and the affinity are per thread on Linux, so :func:`realtime_mode` is entered by the
thread that runs the ECU (the main thread of an ECU process), and left again when the run ends. The memory lock
holds for the whole process and the PM QoS request for the whole system while its file is open: both are taken
by the first ECU thread of a process that enters the mode and given back by the last one to leave it. Python
has no ``mlockall``; it is called from the C library through ctypes.
"""

from __future__ import annotations

import ctypes
import os
import struct
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from canhil.errors import InputError

DEFAULT_PRIORITY = 50  # the middle of SCHED_FIFO's 1..99, below the kernel's own threaded interrupts
_MCL_CURRENT, _MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux
PM_QOS_PATH = "/dev/cpu_dma_latency"  # the kernel's PM QoS interface for the CPU wake-up latency
MEMORY_LOCKED = "memory locked"
WAKE_LATENCY = "CPU wake-up latency 0 us (PM QoS)"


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


class _ProcessWide:
    """A setting that holds beyond the calling thread, taken by every ECU thread that enters the real-time mode:
    the first one sets it, the last one to leave undoes it, so that one ECU ending does not undo it under
    another that still runs in the same process."""

    def __init__(self, take: Callable[[], Any], give_back: Callable[[Any], None]) -> None:
        self._take, self._give_back = take, give_back  # give_back gets what take returned
        self._lock = threading.Lock()
        self._users = 0
        self._handle: Any = None

    def acquire(self) -> None:
        """Hold the setting (raises OSError, and holds nothing, when the system refuses it)."""
        with self._lock:
            if self._users == 0:
                self._handle = self._take()
            self._users += 1

    def release(self) -> None:
        with self._lock:
            self._users -= 1
            if self._users == 0:
                handle, self._handle = self._handle, None
                self._give_back(handle)


def _lock_memory() -> None:
    if ctypes.CDLL(None, use_errno=True).mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def _unlock_memory(_: None) -> None:
    ctypes.CDLL(None, use_errno=True).munlockall()


def _open_pm_qos() -> int:
    """The PM QoS request: 0 µs written as a native 32-bit int; it holds until the file is closed."""
    fd = os.open(PM_QOS_PATH, os.O_WRONLY | os.O_CLOEXEC)
    try:
        os.write(fd, struct.pack("=i", 0))
    except OSError:
        os.close(fd)
        raise
    return fd


_memory_lock = _ProcessWide(_lock_memory, _unlock_memory)
_wake_latency = _ProcessWide(_open_pm_qos, os.close)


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
    """Set SCHED_FIFO ``priority``, lock all memory, pin the calling thread to ``cpu`` (None: do not pin) and
    request a CPU wake-up latency of zero (held until :func:`realtime_mode` ends, or the process does)."""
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
    try:
        _memory_lock.acquire()
        applied.append(MEMORY_LOCKED)
    except OSError as exc:
        refused.append(f"memory lock ({exc.strerror or exc})")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            applied.append(f"CPU {cpu}")
        except OSError as exc:
            refused.append(f"CPU {cpu} ({exc.strerror or exc})")
    try:
        _wake_latency.acquire()
        applied.append(WAKE_LATENCY)
    except OSError as exc:
        refused.append(f"CPU wake-up latency request ({exc.strerror or exc}: {PM_QOS_PATH})")
    return RealtimeSettings(tuple(applied), tuple(refused))


@contextmanager
def realtime_mode(priority: int = DEFAULT_PRIORITY, cpu: int | None = None) -> Iterator[RealtimeSettings]:
    """:func:`enter_realtime` for the duration of a block; afterwards the thread's scheduling policy, priority
    and CPUs are what they were, and once no other thread of the process is in the mode memory is unlocked and
    the wake-up latency request withdrawn."""
    policy, param, cpus = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    settings = enter_realtime(priority, cpu)
    try:
        yield settings
    finally:
        if WAKE_LATENCY in settings.applied:
            _wake_latency.release()
        if MEMORY_LOCKED in settings.applied:
            _memory_lock.release()
        try:
            os.sched_setscheduler(0, policy, param)
            os.sched_setaffinity(0, cpus)
        except OSError:
            pass  # set by this thread a moment ago, so permitted; nothing sensible to do if not
