"""The oscillation measure on signals whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canhil.control.measures import fyf_oscillation, post_steering_window

T = np.arange(0, 6001) / 1000.0
STEER = np.where((T > 1.0) & (T < 4.0), 0.02 * np.sin(2 * np.pi * (T - 1) / 3), 0.0)
SLOW = 500.0 * np.sin(2 * np.pi * (T - 1) / 3) * ((T > 1) & (T < 4))  # the manoeuvre's own force, < 1 Hz


def test_window_starts_when_the_request_is_back_at_zero() -> None:
    start, end = post_steering_window(T, STEER)
    assert start == pytest.approx(4.5, abs=0.002) and end == 6.0  # the end of the manoeuvre's own ringing
    assert post_steering_window(T, STEER, settle_s=0.0)[0] == pytest.approx(4.0, abs=0.002)
    assert post_steering_window(T, np.full_like(T, 0.01)) is None  # steering never ends


def test_limit_cycle_after_steering_is_measured_with_its_frequency() -> None:
    cycle = 800.0 * np.sin(2 * np.pi * 12.0 * T) * (T > 3.0)
    osc = fyf_oscillation(T, SLOW + cycle, STEER)
    assert osc.rms_n == pytest.approx(800 / math.sqrt(2), rel=0.05)
    assert osc.peak_hz == pytest.approx(12.0, abs=0.5)


def test_ringing_that_dies_out_is_not_counted() -> None:
    after = (T - 4.0).clip(0)
    ring = 400.0 * np.sin(2 * np.pi * 6.0 * after) * np.exp(-after / 0.08) * (T > 4.0)
    assert fyf_oscillation(T, SLOW + ring, STEER).rms_n < 0.01 * 400.0


def test_a_well_damped_response_leaves_almost_nothing_above_3_hz() -> None:
    after = (T - 4.0).clip(0)
    decay = 800.0 * after * np.exp(-2.0 * after)  # slow settling after the manoeuvre (peak 150 N)
    osc = fyf_oscillation(T, SLOW + decay, STEER)
    assert osc.rms_n < 0.02 * 500.0


def test_no_window_no_measure() -> None:
    osc = fyf_oscillation(T, SLOW, np.full_like(T, 0.01))
    assert osc.rms_n is None and osc.window_s is None

