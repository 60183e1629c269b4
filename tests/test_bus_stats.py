"""Streaming statistics: exact moments, bounded histogram error, flat memory, load windows."""

from __future__ import annotations

import random
from fractions import Fraction

import pytest

from canhil.bus.stats import FrameCounter, LoadMeter, ResponseStats
from canhil.bus.units import BitTiming
from canhil.errors import InputError


def test_exact_moments_and_exact_percentile_below_2048_ticks() -> None:
    stats = ResponseStats(Fraction(1, 500_000))
    values = list(range(1, 1001))
    random.Random(1).shuffle(values)
    for v in values:
        stats.add(v)
    assert (stats.count, stats.min, stats.max, stats.mean) == (1000, 1, 1000, Fraction(1001, 2))
    assert stats.percentile(99) == 990 and stats.percentile(100) == 1000 and stats.percentile(0.1) == 1
    summary = stats.summary()
    assert summary["p99_s"] == 990 / 500_000 and summary["mean_s"] == 500.5 / 500_000


def test_large_values_within_a_tenth_of_a_percent_and_never_below() -> None:
    rng = random.Random(2)
    values = [rng.randrange(10**6, 10**9) for _ in range(5000)]
    stats = ResponseStats()
    for v in values:
        stats.add(v)
    true_p99 = sorted(values)[int(0.99 * len(values)) - 1]
    p99 = stats.percentile(99)
    assert true_p99 <= p99 <= true_p99 * 1.001


def test_memory_stays_flat() -> None:
    stats = ResponseStats()
    for k in range(30):
        stats.add(2**k)  # touch every power of two below 2^30
    # 2048 exact bins + 1024 for each of the 19 powers of two from 2^11 to 2^29, allocated once
    assert stats.histogram_bins == 2048 + 1024 * 19
    rng = random.Random(3)
    for _ in range(100_000):
        stats.add(rng.randrange(1, 2**30))
    assert stats.histogram_bins == 2048 + 1024 * 19 and stats.count == 100_030


def test_fraction_ticks_and_seconds() -> None:
    stats = ResponseStats(Fraction(1, 1000))
    stats.add(Fraction(5, 2))
    stats.add_seconds(0.004)
    assert stats.min == Fraction(5, 2) and stats.max == 4 and stats.percentile(50) == 3
    empty = ResponseStats().summary()
    assert empty["count"] == 0 and empty["p99_s"] is None
    with pytest.raises(InputError):
        stats.add(-1)
    with pytest.raises(InputError, match="beyond"):
        stats.add(2**63 + Fraction(1, 2))
    with pytest.raises(OverflowError):
        stats._add(2**63)  # the compiled accumulator, as the monitor's loop calls it
    assert (stats.count, stats.total, stats.max) == (2, Fraction(13, 2), 4)  # a refused value counts nowhere


def test_values_at_the_top_of_the_histogram() -> None:
    stats = ResponseStats()
    top = 2**63 - 1
    stats.add(top)
    stats.add(3)
    assert stats.percentile(100) == top and stats.percentile(50) == 3 and stats.total == top + 3


def test_load_windows_split_intervals() -> None:
    meter = LoadMeter(BitTiming(10_000), window_s=0.01)  # 100-bit windows
    meter.add(0, 50)
    meter.add(90, 130)  # 10 bits in window 0, 30 in window 1
    meter.add(250, 260)
    assert meter.windows(300) == [Fraction(60, 100), Fraction(30, 100), Fraction(10, 100)]
    assert meter.windows(200) == [Fraction(6, 10), Fraction(3, 10)]
    assert meter.windows(280)[-1] == Fraction(10, 80)  # a partial last window counts its own length
    assert meter.mean(300) == Fraction(100, 300) and meter.peak(300) == Fraction(6, 10)
    with pytest.raises(InputError):
        LoadMeter(BitTiming(10_000), window_s=0)
    with pytest.raises(InputError, match="at least 1 µs"):
        LoadMeter(BitTiming(10_000), window_s=1e-300)


def test_load_peak_only_from_covered_windows() -> None:
    meter = LoadMeter(BitTiming(10_000), window_s=0.01)  # 100-bit windows
    meter.add(0, 40)  # 40 % in the one full window
    meter.add(100, 110)  # then a 10-bit tail: 100 % of the part of the window the run covers
    assert meter.windows(110)[-1] == 1
    assert meter.peak_window(110) == (Fraction(40, 100), 0)
    short = LoadMeter(BitTiming(10_000), window_s=0.01)
    short.add(0, 40)
    assert short.peak_window(90) == (Fraction(40, 90), None)  # no complete window: the mean over the run
    assert meter.peak_window(250, begin=50) == (Fraction(10, 100), 1)  # window 0 is cut at the start


def test_load_windows_are_sparse() -> None:
    meter = LoadMeter(BitTiming(500_000), window_s=0.001)  # 500-bit windows
    meter.add(0, 111)
    meter.add(500_000 * 10**9, 500_000 * 10**9 + 111)  # a billion seconds later
    assert meter.busy_windows() == [(0, 111), (10**12, 111)]
    assert meter.peak(500_000 * 10**9 + 111) == Fraction(111, 500)


def test_frame_counter() -> None:
    counter = FrameCounter()
    for kind in ["data", "data", "remote", "error"]:
        counter.add(kind)
    assert counter.per_second(2) == {"data": 1.0, "remote": 0.5, "error": 0.5}


def test_the_monitor_counts_each_frame_under_its_tag_or_its_tags_name_else_its_id() -> None:
    """A restbus frame is tagged with its message's name, an ECU's own frame with its codec (which has a name),
    anything else falls back to the frame's candump ID; lost frames count as lost, not as responses."""
    from types import SimpleNamespace

    from canhil.bus.engine import BusEngine
    from canhil.bus.frame import Frame
    from canhil.bus.stats import BusMonitor

    timing = BitTiming(500_000)
    engine = BusEngine(timing)
    engine.add_node("n")
    tags = ["Restbus", SimpleNamespace(name="Own"), SimpleNamespace(name="Own"), object(), SimpleNamespace(name=7)]
    for i, tag in enumerate(tags):
        engine.queue("n", Frame(0x100 + i, bytes([i])), 0, tag)
    records = engine.advance(10_000)
    records[1].lost = True
    monitor = BusMonitor(timing)
    assert monitor.frames([]) == []
    assert monitor.frames(records) == [r for r in records if not r.lost]
    counts = {name: (m.response.count, m.lost) for name, m in monitor.messages.items()}
    assert counts == {"Restbus": (1, 0), "Own": (1, 1), "103": (1, 0), 7: (1, 0)}  # a name not a string: as it is
