"""A controller under test that misbehaves: the loop stays safe and the user is told what, when, and where.

Each controller here is good except from 1.5 s to 2 s of the single lane change, when it misbehaves in one way.
For each: the fault is recorded with its kind, count, first time and message; the vehicle fell back to the
driver's steering while it lasted (every command of that half second said FAULT, so none steered); and once the
controller behaves again the loop closes again. An exception comes with the user's own traceback, not canhil's.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

import canhil
import canhil.hil as hil
from canhil.errors import DutError, InputError

BAD_FROM_S, BAD_UNTIL_S = 1.5, 2.0


class Pi:
    period_s = 0.01

    def __init__(self) -> None:
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def good(self, inputs):
        error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
        self.integral += error * self.period_s
        return {"FyfDemand": -40_000.0 * error - 200_000.0 * self.integral}

    def step(self, t_s, inputs):
        out = self.good(inputs)
        return self.bad(out) if BAD_FROM_S <= t_s < BAD_UNTIL_S else out

    def bad(self, out):
        raise NotImplementedError


class Raises(Pi):
    def bad(self, out):
        return {"FyfDemand": out["FyfDemand"] / 0}


class ReturnsNan(Pi):
    def bad(self, out):
        return {"FyfDemand": math.nan}


class SteersToInfinity(Pi):
    def bad(self, out):
        return {**out, "SteerAngleCmd": -math.inf}


class ForgetsTheDemand(Pi):
    def bad(self, out):
        return {"SteerAngleCmd": 0.0}


class MisspellsTheDemand(Pi):
    def bad(self, out):
        return {"FyfDemand": out["FyfDemand"], "FyfDemnad": 0.0}


class SetsTheStatusItself(Pi):
    def bad(self, out):
        return {**out, "CtrlStatus": 1}


class ReturnsANumber(Pi):
    def bad(self, out):
        return out["FyfDemand"]


class ReturnsText(Pi):
    def bad(self, out):
        return {"FyfDemand": "150 N"}


class ReturnsAnArray(Pi):
    def bad(self, out):
        return {"FyfDemand": np.array([out["FyfDemand"]])}


CASES = [
    (Raises, "exception", r"step\(\) raised ZeroDivisionError: float division by zero \(test_hil_bad_dut\.py, "
                          r"line \d+, in bad\)"),
    (ReturnsNan, "non_finite", r"step\(\) returned FyfDemand = nan"),
    (SteersToInfinity, "non_finite", r"step\(\) returned SteerAngleCmd = -inf"),
    (ForgetsTheDemand, "missing_output", r"step\(\) returned no 'FyfDemand'"),
    (MisspellsTheDemand, "unknown_output", r"unknown signal 'FyfDemnad' .*did you mean 'FyfDemand'\?"),
    (SetsTheStatusItself, "unknown_output", r"unknown signal 'CtrlStatus' .*canhil sets CtrlStatus itself"),
    (ReturnsANumber, "wrong_type", r"step\(\) returned float, not a mapping of command signals"),
    (ReturnsText, "wrong_type", r"step\(\) returned FyfDemand = '150 N' \(str\), not a number"),
    (ReturnsAnArray, "wrong_type", r"step\(\) returned FyfDemand = array\(.*\) \(ndarray\), not a number"),
]


@pytest.mark.parametrize("controller, kind, message", CASES, ids=[c[0].__name__ for c in CASES])
def test_a_misbehaving_controller_is_diagnosed_and_the_vehicle_falls_back(controller, kind, message):
    r = hil.run(controller(), bus="ideal")
    assert set(r.faults) == {kind}
    fault = r.faults[kind]
    assert fault.count == 50  # every period of the half second
    assert fault.first_s == pytest.approx(BAD_FROM_S, abs=0.011) and fault.last_s < BAD_UNTIL_S
    assert __import__("re").search(message, fault.message), fault.message
    # the vehicle fell back while it lasted (none of those commands steered), and took the controller back after
    t, controlled = r.series["t"], r.series["controlled"]
    window = (t > BAD_FROM_S + 0.02) & (t < BAD_UNTIL_S)
    assert not controlled[window].any()
    assert controlled[t > BAD_UNTIL_S + 0.02].all()
    assert r.metrics["fallback_events"]["vehicle"] == 1
    assert r.metrics["controller"]["commands"]["FAULT"] == 50
    assert r.verdict["no_faults"].failed and r.verdict["no_fallback"].failed
    assert kind in r.verdict["no_faults"].message


def test_the_user_sees_their_own_traceback_not_canhils():
    fault = hil.run(Raises(), bus="ideal", duration_s=1.6).faults["exception"]
    tb = fault.traceback
    assert tb.startswith("Traceback (most recent call last):")
    assert f'File "{__file__}"' in tb and "in bad" in tb and "out[\"FyfDemand\"] / 0" in tb
    assert tb.rstrip().endswith("ZeroDivisionError: float division by zero")
    assert os.path.dirname(canhil.__file__) not in tb  # none of canhil's frames


def test_a_reset_that_raises_is_recorded_and_the_run_goes_on():
    class ResetRaises(Pi):
        def reset(self):
            raise RuntimeError("cannot reset")

        def bad(self, out):
            return out

    r = hil.run(ResetRaises(), bus="ideal", duration_s=1.0)
    fault = r.faults["exception"]
    assert fault.count == 1 and fault.first_s == 0.0  # the reset at the start of the run
    assert fault.message.startswith("reset() raised RuntimeError: cannot reset (test_hil_bad_dut.py")
    assert r.metrics["commands_applied"] > 90


@pytest.mark.parametrize("obj, says", [
    (object(), "has no step(t_s, inputs) method"),
    (type("NoPeriod", (), {"step": lambda self, t, i: {}})(), "has no period_s"),
    (type("Slow", (), {"period_s": 60.0, "step": lambda self, t, i: {}})(), "period_s must be a number of seconds "
                                                                             "from 0.0001 to 10, got 60.0"),
    (type("Nan", (), {"period_s": math.nan, "step": lambda self, t, i: {}})(), "period_s must be"),
    (type("Weak", (), {"period_s": 0.01, "u_max": -5, "step": lambda self, t, i: {}})(), "u_max must be a positive"),
    (type("OddReset", (), {"period_s": 0.01, "reset": 3, "step": lambda self, t, i: {}})(), "reset must be a method"),
])
def test_an_object_that_is_no_controller_is_refused_before_the_run(obj, says):
    with pytest.raises(DutError, match=__import__("re").escape(says)):
        hil.run(obj)


def test_a_u_max_beyond_what_the_command_frame_carries_is_refused():
    greedy = type("Greedy", (), {"period_s": 0.01, "u_max": 20_000.0, "step": lambda self, t, i: {}})()
    with pytest.raises(InputError, match="u_max 20000 N is beyond what FyfDemand can carry"):
        hil.run(greedy)


def test_a_period_s_property_that_raises_is_the_users_error_in_one_line():
    class Broken:
        @property
        def period_s(self):
            return 1 / 0

        def step(self, t, inputs):
            return {}

    with pytest.raises(DutError, match=r"reading 'period_s' raised ZeroDivisionError: division by zero "
                                       r"\(test_hil_bad_dut\.py, line \d+, in period_s\)") as info:
        hil.run(Broken())
    assert "return 1 / 0" in info.value.user_traceback
