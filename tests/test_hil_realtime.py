"""canhil.hil.run_realtime: the same controller object with both ECUs on the wall clock (python-can virtual).

What real time guarantees on a busy host is asserted, not how well it keeps time: the loop runs and closes, a
step slower than its period is an overrun fault whose command is not sent (the vehicle falls back), and a step
that never returns does not hang the run. The vehicle may run a second late (a loaded host), not stop.
"""

from __future__ import annotations

import threading
import time

import pytest

import canhil.hil as hil


class Pi:
    period_s = 0.01

    def __init__(self) -> None:
        self.integral = 0.0
        self.calls = 0

    def step(self, t_s, inputs):
        self.calls += 1
        error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
        self.integral += error * self.period_s
        return {"FyfDemand": -40_000.0 * error - 200_000.0 * self.integral}


@pytest.mark.slow
def test_the_controller_runs_on_the_wall_clock():
    pi = Pi()
    r = hil.run_realtime(pi, bus="ideal", duration_s=1.5, max_lateness_s=1.0)
    m = r.metrics
    assert m["mode"] == "real-time" and m["controller"]["mode"] == "real-time"
    assert m["commands_applied"] > 50 and pi.calls == m["controller"]["dut"]["steps"]
    assert "exception" not in r.faults
    assert m["lateness_s"]["count"] > 0 and "lateness_s" in m["controller"]
    assert len(r.series["t"]) >= 1501 and r.verdict["loop_closed"].value > 0  # it ends when the wall clock does


class Sleepy(Pi):
    """From 0.5 s on, each step sleeps 60 ms: longer than its 10 ms period and the vehicle's 50 ms timeout."""

    def step(self, t_s, inputs):
        out = super().step(t_s, inputs)
        if t_s > 0.5:
            time.sleep(0.06)
        return out


@pytest.mark.slow
def test_a_step_longer_than_its_period_is_an_overrun_and_the_vehicle_falls_back():
    r = hil.run_realtime(Sleepy(), bus="ideal", duration_s=1.5, max_lateness_s=1.0)
    overrun = r.faults["overrun"]
    assert overrun.count >= 5 and overrun.first_s > 0.5
    assert "longer than its period of 10 ms (its command was not sent)" in overrun.message
    assert r.metrics["fallback_events"]["vehicle"] >= 1
    assert not r.series["controlled"][r.series["t"] > 1.0].any()


@pytest.mark.slow
def test_a_step_that_never_returns_does_not_hang_the_run():
    release = threading.Event()

    class Stuck(Pi):
        def step(self, t_s, inputs):
            if t_s > 0.3:
                release.wait(30)
            return super().step(t_s, inputs)

    try:
        started = time.monotonic()
        r = hil.run_realtime(Stuck(), bus="ideal", duration_s=1.0, stuck_after_s=0.5, max_lateness_s=1.0)
        assert time.monotonic() - started < 10
    finally:
        release.set()  # let the controller's thread end
    assert "had not returned 0.5 s after the run ended" in r.faults["overrun"].message
    assert r.metrics["fallback_events"]["vehicle"] >= 1 and not r.verdict["no_faults"].passed
