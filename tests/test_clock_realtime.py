"""The real-time clock measures how late each event runs and stops a run that falls too far behind."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys
import time

import pytest

from canhil.clock import RealTimeClock
from canhil.errors import CanhilError, LatenessError


def test_lateness_of_every_event_is_measured_and_overruns_counted():
    seen: list[int] = []
    clock = RealTimeClock(1.0, max_lateness_ns=10**9, on_lateness=seen.append)
    ticks = []

    def tick() -> None:
        ticks.append(clock.now())
        if len(ticks) == 3:
            time.sleep(0.03)  # the next two 10 ms slots are missed

    clock.every(10_000_000, tick)
    clock.run(until=95_000_000)
    assert len(seen) == len(ticks) == 10
    assert max(seen) >= 10_000_000 and clock.worst_lateness_ns == max(seen)
    assert clock.overruns >= 1  # a periodic task that ran a whole period late


def test_falling_behind_past_the_bound_is_a_one_line_error_naming_scale_and_lateness():
    clock = RealTimeClock(0.5, max_lateness_ns=5_000_000)
    clock.call_at(0, lambda: time.sleep(0.02))  # 20 ms wall = 40 ms emulated at scale 0.5
    clock.call_at(1_000_000, lambda: None)
    with pytest.raises(LatenessError) as info:
        clock.run()
    text = str(info.value)
    assert isinstance(info.value, CanhilError) and isinstance(info.value, TimeoutError)
    assert "--time-scale 0.5" in text and "ms late" in text and "bound 5 ms" in text and "\n" not in text


def test_time_zero_is_the_start_of_the_run_not_the_set_up():
    clock = RealTimeClock(1.0, max_lateness_ns=20_000_000)
    clock.call_at(0, lambda: None)
    time.sleep(0.05)  # building the ECUs must not count as lateness
    clock.run()
    assert clock.worst_lateness_ns < 20_000_000


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))


def _vehicle(*extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "canhil", "vehicle", "--interface", "virtual", "--channel",
                             "canhil-lateness", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_limit_memory)


def test_a_time_scale_this_host_cannot_follow_ends_with_the_lateness_error():
    """100 times faster than real time is beyond any host: the run ends at once, in bounded memory."""
    proc = _vehicle("--time-scale", "0.01", "--duration", "0.2")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "real time fell behind" in err and "--time-scale 0.01" in err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ends_a_run_that_is_falling_behind_within_a_second(tmp_path, sig):
    """Measured to the summary on disk: the interpreter's own teardown afterwards is not the run's."""
    ready, summary = tmp_path / "ready", tmp_path / "summary.json"
    proc = _vehicle("--time-scale", "0.05", "--max-lateness", "0.25", "--duration", "600", "--ready-file",
                    str(ready), "--summary", str(summary))
    deadline = time.monotonic() + 60
    while not ready.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)  # twenty times faster than real time: the run is falling behind by now
    if proc.poll() is not None:
        pytest.skip(f"the run ended before the signal: {proc.stderr.read().strip()}")
    t0 = time.monotonic()
    proc.send_signal(sig)
    while not summary.exists() and proc.poll() is None:
        time.sleep(0.005)
    latency = time.monotonic() - t0
    _, err = proc.communicate(timeout=30)
    if "real time fell behind" in err:
        pytest.skip(f"the bound was reached before the signal was handled: {err.strip()}")
    assert proc.returncode == 0 and summary.exists(), err
    assert latency < 1.0


def _poll_timeouts(clock: RealTimeClock) -> list[float]:
    """The timeouts a clock polls with on its way to one event 30 ms ahead."""
    timeouts: list[float] = []

    def poll(timeout: float) -> bool:
        timeouts.append(timeout)
        time.sleep(timeout)
        return False

    clock.add_poller(poll)
    clock.call_at(30_000_000, lambda: None)
    clock.run()
    return timeouts


def test_a_real_time_thread_blocks_until_just_before_its_event_even_busy_waiting_where_the_kernel_throttles():
    busy = _poll_timeouts(RealTimeClock(busy=True))
    assert max(busy) == 0.0  # busy-waiting: never a blocking wait
    fifo = RealTimeClock(busy=True)
    fifo.run_as_fifo(throttled=True)  # a SCHED_FIFO thread that never blocked would be stopped by the kernel
    waits = _poll_timeouts(fifo)
    assert sum(waits) > 0.025  # blocked for nearly all of the 30 ms
    unthrottled = RealTimeClock(busy=True)
    unthrottled.run_as_fifo(throttled=False)
    assert max(_poll_timeouts(unthrottled)) == 0.0
