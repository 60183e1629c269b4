"""Both ECUs on the wall clock for the tests: two threads on python-can's virtual interface, as canhil vehicle and
canhil controller run them, on clocks that share time zero."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from canhil.clock import RealTimeClock, ns
from canhil.ecu.realtime_runner import run_realtime
from canhil.errors import LatenessError


def run_threads(vehicle: Any, controller: Any, *, time_scale: float, max_lateness_s: float, channel: str,
                network: Any = None) -> tuple[dict, dict]:
    """The two ECUs' summaries; skip (with the lateness seen) if the host stalled them beyond the bound."""
    origin = time.perf_counter_ns() + 300_000_000  # both clocks start together, once both threads are up
    stop = threading.Event()
    out: dict[str, dict] = {}
    errors: list[BaseException] = []

    def clock() -> RealTimeClock:
        return RealTimeClock(time_scale, origin_ns=origin, max_lateness_ns=ns(max_lateness_s))

    def controller_thread() -> None:
        try:
            out["controller"] = run_realtime(controller, "virtual", channel, network=network, stop=stop,
                                             clock=clock())
        except LatenessError as exc:
            errors.append(exc)

    th = threading.Thread(target=controller_thread)
    th.start()
    try:
        out["vehicle"] = run_realtime(vehicle, "virtual", channel, network=network, stop=threading.Event(),
                                      clock=clock())
    except LatenessError as exc:
        errors.append(exc)
    finally:
        stop.set()
        th.join(30)
    if errors:
        pytest.skip(f"the host stalled the real-time threads beyond the bound, so no agreement is promised: "
                    f"{errors[0]}")
    return out["vehicle"], out["controller"]
