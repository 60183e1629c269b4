"""The arbitration engine: who wins, when frames start and end, queue disciplines, the call protocol."""

from __future__ import annotations

import copy
import pickle
from fractions import Fraction

import pytest

from canhil.bus.engine import BusEngine, FrameRecord
from canhil.bus.frame import Frame, exact_bits, worst_bits
from canhil.bus.units import BitTiming
from canhil.errors import BusError, InputError


def run_all(engine: BusEngine) -> list[FrameRecord]:
    """Drive the engine the way the ECU layer does: jump from event to event."""
    out: list[FrameRecord] = []
    while (t := engine.next_event_time()) is not None:
        out += engine.advance(t)
    return out


def bus(*nodes: str, **kw) -> BusEngine:
    engine = BusEngine(BitTiming(500_000), **kw)
    for name in nodes:
        engine.add_node(name)
    return engine


def test_single_frame_takes_its_exact_length() -> None:
    engine = bus("a")
    frame = Frame.parse("044#2A366C2BBA")
    rec = engine.queue("a", frame, 10, tag="x")
    assert engine.next_event_time() == 10 + 90
    assert engine.advance(99) == [] and engine.advance(100) == [rec]
    assert (rec.start, rec.end, rec.retries, rec.lost, rec.tag, rec.bits) == (10, 100, 0, False, "x", 90)
    assert rec.response == 90 and engine.next_event_time() is None


def test_mixed_11_and_29_bit_and_remote_arbitration_order() -> None:
    frames = {
        "ext_remote": Frame(0x123 << 18, extended=True, remote=True),
        "ext_data": Frame(0x123 << 18, b"\x01", extended=True),
        "std_remote": Frame(0x123, remote=True, dlc=1),
        "std_data": Frame(0x123, b"\x01"),
        "std_lower": Frame(0x124, b"\x01"),
        "ext_higher": Frame(0x122 << 18 | 0x3FFFF, b"\x01", extended=True),
    }
    engine = bus(*frames)
    for name, frame in frames.items():
        engine.queue(name, frame, 0)
    order = [r.node for r in run_all(engine)]
    assert order == ["ext_higher", "std_data", "std_remote", "ext_data", "ext_remote", "std_lower"]


def test_back_to_back_frames_and_waiting_while_busy() -> None:
    engine = bus("hi", "lo")
    lo = engine.queue("lo", Frame(0x700, bytes(8)), 0)
    hi = engine.queue("hi", Frame(0x001, bytes(8)), 5)  # arrives while "lo" is on the wire
    run_all(engine)
    assert lo.start == 0 and hi.start == lo.end == exact_bits(lo.frame)
    assert hi.end == hi.start + exact_bits(hi.frame)


def test_frame_queued_at_the_idle_instant_takes_part_in_that_arbitration() -> None:
    engine = bus("a", "low", "high")
    first = engine.queue("a", Frame(0x100, bytes(2)), 0)
    low = engine.queue("low", Frame(0x600), 3)
    idle = engine.next_event_time()
    assert engine.advance(idle) == [first] and first.end == idle
    high = engine.queue("high", Frame(0x010), first.end)
    run_all(engine)
    assert high.start == first.end and low.start == high.end


def test_priority_queue_versus_fifo_priority_inversion() -> None:
    def medium_start(queue: str) -> tuple[int, int]:
        engine = BusEngine(BitTiming(500_000))
        engine.add_node("ecu", queue)
        engine.add_node("other")
        engine.queue("ecu", Frame(0x700), 0)
        low = engine.queue("ecu", Frame(0x600), 1)  # both wait behind 0x700 on the wire
        high = engine.queue("ecu", Frame(0x050), 2)
        medium = engine.queue("other", Frame(0x300), 3)
        run_all(engine)
        assert low.end is not None
        return high.start, medium.start

    high, medium = medium_start("priority")
    assert high < medium
    high, medium = medium_start("fifo")
    assert medium < high  # 0x050 waits behind 0x600 at its own node, so 0x300 overtakes it


def test_worst_length_charges_worst_case_bits() -> None:
    engine = bus("a")
    frame = Frame(0x044, b"\x2a\x36\x6c\x2b\xba")
    rec = engine.queue("a", frame, 0, length="worst")
    run_all(engine)
    assert rec.bits == worst_bits(frame) == 105 and rec.end == 105


def test_fractional_release_times_stay_exact() -> None:
    engine = bus("a")
    at = Fraction(625, 2)
    rec = engine.queue("a", Frame(0x1), at)
    run_all(engine)
    assert rec.start == at and rec.response == exact_bits(rec.frame)


def test_three_message_example_reaches_the_revised_bound() -> None:
    """Three 1 ms frames, periods 2.5/3.5/3.5 ms, synchronous release: the lowest reaches 3.5 ms, not 3.0."""
    bitrate = 125_000  # 7 data bytes worst case = 125 bits = 1 ms
    periods_ms = {"A": Fraction(5, 2), "B": Fraction(7, 2), "C": Fraction(7, 2)}
    ids = {"A": 0x10, "B": 0x20, "C": 0x30}
    engine = bus(*periods_ms)
    releases = sorted((k * period * bitrate / 1000, name) for name, period in periods_ms.items() for k in range(12))
    for at, name in releases:
        engine.queue(name, Frame(ids[name], bytes(7)), at, length="worst")
    worst = {}
    for rec in run_all(engine):
        worst[rec.node] = max(worst.get(rec.node, 0), rec.response)
    assert BitTiming(bitrate).to_seconds(worst["C"]) == Fraction(35, 10_000)


def test_protocol_errors() -> None:
    engine = bus("a")
    engine.queue("a", Frame(1), 100)
    with pytest.raises(BusError, match="time order"):
        engine.queue("a", Frame(1), 50)
    with pytest.raises(BusError, match="no node 'b'"):
        engine.queue("b", Frame(1), 200)
    engine.advance(300)
    with pytest.raises(BusError, match="already advanced"):
        engine.advance(200)
    with pytest.raises(BusError, match="time order"):
        engine.queue("a", Frame(1), 299)
    with pytest.raises(BusError, match="already on the bus"):
        engine.add_node("a")
    with pytest.raises(InputError):
        engine.add_node("c", "lifo")
    with pytest.raises(InputError, match="length"):
        engine.queue("a", Frame(1), 300, length="best")
    with pytest.raises(InputError, match="bit times"):
        engine.queue("a", Frame(1), 300.5)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="bit times"):
        engine.advance(400.0)  # type: ignore[arg-type]


@pytest.mark.parametrize("bitrate", [0, -500_000, 1.5, True])
def test_bitrate_must_be_a_positive_integer(bitrate: object) -> None:
    with pytest.raises(InputError, match="bit rate"):
        BitTiming(bitrate)  # type: ignore[arg-type]


def test_a_bit_timing_is_a_value_compared_by_its_rates_and_cannot_change() -> None:
    fd = BitTiming(500_000, data_bitrate=2_000_000)
    assert fd == BitTiming(500_000, 2_000_000) and hash(fd) == hash(BitTiming(500_000, 2_000_000))
    assert fd != BitTiming(500_000) and BitTiming(500_000) != BitTiming(250_000) and fd != (500_000, 2_000_000)
    assert pickle.loads(pickle.dumps(fd)) == fd and copy.deepcopy(fd) == fd
    assert repr(fd) == "BitTiming(bitrate=500000, data_bitrate=2000000)"
    with pytest.raises(AttributeError, match="immutable"):
        fd.bitrate = 1_000_000  # type: ignore[misc]
    with pytest.raises(InputError, match="bit rate"):
        BitTiming(500_000, data_bitrate=9_000_000)


def test_time_conversions() -> None:
    timing = BitTiming(500_000)
    assert timing.bits_at(0.001) == 500 and timing.bits_at(Fraction(1, 3_000_000)) == 1
    assert timing.to_seconds(250) == Fraction(1, 2000) and timing.seconds(250) == 0.0005
    assert timing.bits_ceil(1_001) == 1 and timing.bits_floor(1_999) == 0 and timing.bits_floor(2_000) == 1
    assert timing.ns_ceil(1) == 2_000 and timing.ns_ceil(Fraction(1, 3)) == 667


def test_backlog_counts_frames_not_yet_finished() -> None:
    engine = bus("a", "b")
    for k in range(3):
        engine.queue("a", Frame(0x100 + k, bytes(8)), 0)
    engine.queue("b", Frame(0x050), 500)
    assert engine.backlog == 4
    engine.advance(engine.next_event_time())
    assert engine.backlog == 3
    run_all(engine)
    assert engine.backlog == 0
