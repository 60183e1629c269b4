"""One ECU on the wall clock, over a python-can interface: ``canhil vehicle``, ``controller``, ``attack run``.

Apart from :mod:`canhil.ecu.runner` (virtual time, ``canhil sim``) so that a simulation does not import what
only real time needs: :mod:`canhil.clock.realtime` (ctypes), threading and the signal handling.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

from canhil.bus.stats import ResponseStats, delay_summary
from canhil.clock import NS_PER_S, Clock, RealTimeClock, ns
from canhil.clock.realtime import RealtimeSettings, default_cpu, realtime_mode, rt_throttled
from canhil.codec.network import open_network
from canhil.codec.roles import RoleMap
from canhil.ecu.protocol import Ecu, EcuSpec, StampedEcu
from canhil.ecu.runner import closing_if_any
from canhil.ecu.transport import Transport, open_bus
from canhil.pending import signal_received


@contextmanager
def _realtime(role: str, enabled: bool) -> Iterator[RealtimeSettings | None]:
    """The real-time mode of ``--realtime`` for one ECU's run (nothing when not enabled), said on stderr."""
    if not enabled:
        yield None
        return
    with realtime_mode(cpu=default_cpu(role)) as settings:
        sys.stderr.write(f"canhil {role}: {settings.message()}\n")  # one write: two ECU threads keep whole lines
        yield settings


@contextmanager
def stop_on_signals(clock: Clock) -> Iterator[None]:
    """SIGINT/SIGTERM stop the clock after the current event, so the ECU can finish cleanly; a second signal
    interrupts at once (KeyboardInterrupt, exit status 130) whatever the ECU is doing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    signalled = False

    def handler(signum: int, frame: Any) -> None:
        nonlocal signalled
        if signalled:
            raise KeyboardInterrupt
        signalled = True
        clock.stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    if signal_received() is not None:  # signalled while the ECU was loading: the run ends as it begins
        handler(signal_received(), None)
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def run_realtime(spec: EcuSpec, interface: str, channel: str, *,
                 time_scale: float = 1.0, duration_s: float | None = None, dbc: str | Path | None = None,
                 network: RoleMap | str | Path | None = None,
                 clock: RealTimeClock | None = None, stop: threading.Event | None = None,
                 on_ready: Callable[[], None] | None = None, busy_wait: bool = False,
                 max_lateness_s: float | None = None, realtime: bool = False,
                 on_finish: Callable[[Ecu], None] | None = None,
                 attach: Callable[[Clock, Ecu], None] | None = None) -> dict[str, Any]:
    """One ECU on the wall clock: until its spec says its run ends (the vehicle's scenario, an attack's end),
    ``duration_s``, a signal or ``stop``.

    The clock stops the run with :class:`canhil.errors.LatenessError` once an event runs more than
    ``max_lateness_s`` (default: the spec's, three controller periods for the ECUs of the loop) of emulated time
    late; the summary reports the
    lateness of every event (``lateness_s``) and the periodic tasks that overran their period.
    ``realtime`` asks Linux for a SCHED_FIFO priority, locked memory and a CPU of its own for the calling
    thread, and a CPU wake-up latency of zero (:mod:`canhil.clock.realtime`); what it refuses is said on stderr
    and in the summary, and the run goes on without it. ``attach`` is shown the clock and the ECU before it
    starts (a live view's tap); ``on_finish`` is given the ECU once its run is over (to keep what the summary
    does not hold, such as the vehicle's recorded series). ``network``/``dbc``: see
    :func:`canhil.codec.network.open_network`.
    """
    db, contract = open_network(network, dbc, cantools=True)
    spec.check(db, contract)  # what it needs of the network, before anything starts
    clock = clock or RealTimeClock(time_scale, busy=busy_wait)
    if clock.max_lateness_ns is None:
        clock.max_lateness_ns = ns(max_lateness_s) if max_lateness_s is not None else spec.lateness_bound_ns(contract)
    lateness = ResponseStats()
    clock.on_lateness = lateness.add
    trace = spec.open_trace()
    with closing_if_any(trace), _realtime(spec.role, realtime) as settings:
        if settings is not None and settings.fifo:
            throttled = rt_throttled()
            if throttled and clock.busy:
                sys.stderr.write(f"canhil {spec.role}: real-time: busy-waiting only the last "
                                 f"{1e3 * clock.FIFO_SPIN_S:g} ms before each event: this kernel stops a real-time "
                                 "thread that never blocks for 50 ms of every second (sched_rt_runtime_us)\n")
            clock.run_as_fifo(throttled=throttled)
        bus = open_bus(interface, channel)
        try:
            with stop_on_signals(clock) if stop is None else nullcontext():
                transport = Transport(bus, lambda f: ecu.on_frame(f), lambda: clock.now() / NS_PER_S)
                ecu: Ecu = spec.build(clock, contract, db, transport.send, trace)
                if isinstance(ecu, StampedEcu):
                    ecu.receive_timestamp = lambda: transport.timestamp_s
                transport.accept_only(ecu.receives)
                clock.add_poller(transport.poll)
                if attach is not None:
                    attach(clock, ecu)
                if stop is not None:
                    clock.every(10_000_000, lambda: clock.stop() if stop.is_set() else None, priority=9)
                ecu.start()
                if on_ready is not None:
                    on_ready()
                clock.run(until=spec.until_ns(duration_s))
                summary = ecu.finish()
                if on_finish is not None:
                    on_finish(ecu)
        finally:
            bus.shutdown()
    summary["mode"] = "real-time"
    summary["role"] = spec.role
    summary["time_scale"] = clock.time_scale
    summary["duration_s"] = clock.now() / NS_PER_S
    bound = clock.max_lateness_ns
    summary["lateness_s"] = {**delay_summary(lateness), "overruns": clock.overruns,
                             "bound_s": None if bound is None else bound / NS_PER_S}
    if settings is not None:
        summary["realtime"] = settings.to_dict()
    return summary
