"""Restbus releases, and simulated response times checked against the analysis."""

from __future__ import annotations

import heapq
import random
from fractions import Fraction
from pathlib import Path

import cantools
import pytest

from canhil.bus.frame import exact_bits
from canhil.bus.restbus import PeriodicMessage, Restbus
from canhil.bus.rta import MessageSpec, analyze, specs_from_database
from canhil.bus.session import BusSession
from canhil.bus.units import BitTiming
from canhil.errors import InputError

DBC_PATH = Path(__file__).parents[1] / "dbc" / "canhil.dbc"


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC_PATH)


def worst_observed(bitrate: int, restbus: Restbus, until: int) -> dict[str, Fraction]:
    bus = BusSession(BitTiming(bitrate), restbus=restbus)
    worst: dict[str, Fraction] = {}
    for rec in bus.run(until):
        worst[rec.tag] = max(worst.get(rec.tag, 0), rec.response)
    assert not any(m.lost for m in bus.monitor.messages.values())
    return {name: bus.timing.to_seconds(bits) for name, bits in worst.items()}


def test_synchronous_releases_are_exact_multiples_of_the_period(db) -> None:
    rb = Restbus.from_database(db, BitTiming(500_000), payload="zeros")
    first = list(rb.releases(0))
    assert [r.message for r in first] == [m.name for m in db.messages if m.cycle_time]
    later = [r for r in rb.releases(500_000) if r.message == "ESC_WheelSpeeds"]  # 10 ms = 5000 bits
    assert [r.time for r in later] == [5000 * k for k in range(1, 101)]
    assert later[0].node == "ESC" and later[0].frame.data == bytes(8) and later[0].length == "exact"


def test_fractional_periods_do_not_drift() -> None:
    msg = PeriodicMessage("m", "n", 0x10, False, 1, Fraction(1000, 3))
    rb = Restbus([msg])
    times = [r.time for r in rb.releases(Fraction(1000 * 3000, 3))]
    assert times[3000] == 1_000_000 and times[1] == Fraction(1000, 3) and len(times) == 3001


def test_payloads_and_jitter_are_the_draws_of_pythons_random_generator() -> None:
    # the reference is random.Random itself, drawn in the documented order: release 0 of every message at
    # construction (its jitter), then per release the next release's jitter and then the payload
    msgs = [PeriodicMessage(f"m{n}", "n", 0x10 + n, False, n, Fraction(1000 + 7 * n), jitter=Fraction(37 + n, 2))
            for n in range(9)]  # every payload length 0..8, jitter bounds ceil((37 + n) / 2)
    rb = Restbus(msgs, seed=5)
    got = list(rb.releases(30_000))
    rng = random.Random("5:payload")
    heap = [(rng.randrange(-(-(37 + i) // 2)), i, 0) for i in range(len(msgs))]
    heapq.heapify(heap)
    want = []
    while heap[0][0] <= 30_000:
        t, i, k = heapq.heappop(heap)
        heapq.heappush(heap, ((k + 1) * (1000 + 7 * i) + rng.randrange(-(-(37 + i) // 2)), i, k + 1))
        want.append((t, f"m{i}", rng.randbytes(i)))
    assert [(r.time, r.message, r.frame.data) for r in got] == want and len(want) > 250
    assert rb._schedule.rng_state() == rng.getstate()[1]  # and the stream goes on where Python's would


def test_restbus_frames_queued_by_the_core_are_the_frames_releases_give() -> None:
    msgs = [PeriodicMessage("a", "n", 0x123, False, 8, Fraction(500)), PeriodicMessage("b", "m", 0x1ABCDE, True, 5,
                                                                                          Fraction(1000, 3))]
    bus = BusSession(BitTiming(500_000), restbus=Restbus(msgs, seed=3))
    recs = sorted(bus.run(20_000), key=lambda r: (r.queued, r.tag))  # release order (the bus delivers by priority)
    rels = list(Restbus(msgs, seed=3).releases(20_000))
    assert [(r.tag, r.queued, r.frame, r.bits) for r in recs] == \
        [(x.message, x.time, x.frame, exact_bits(x.frame)) for x in rels[:len(recs)]]
    assert any(type(r.queued) is Fraction for r in recs) and len(recs) > 60


def test_random_phasing_is_seeded_and_within_one_period(db) -> None:
    def offsets(seed: int) -> dict[str, Fraction]:
        rb = Restbus.from_database(db, BitTiming(500_000), phasing="random", seed=seed)
        return {m.name: m.offset for m in rb.messages}

    a, b = offsets(1), offsets(2)
    assert a == offsets(1) and a != b
    periods = {m.name: Fraction(m.cycle_time, 1000) * 500_000 for m in db.messages}
    assert all(0 <= off < periods[name] for name, off in a.items())


def test_jitter_stays_within_its_bound_and_order_is_kept(db) -> None:
    rb = Restbus.from_database(db, BitTiming(500_000), jitter_s=0.0005)  # 250 bits
    rels = list(rb.releases(500_000))
    assert [r.time for r in rels] == sorted(r.time for r in rels)
    fast = [r.time for r in rels if r.message == "ESC_WheelSpeeds"]
    offsets = [t - 5000 * k for k, t in enumerate(fast)]
    assert all(0 <= off < 250 for off in offsets) and len(set(offsets)) > 10


def test_exclusions_and_payloads(db) -> None:
    rb = Restbus.from_database(db, BitTiming(500_000), senders_excluded=["VDM", "LCC"],
                               messages_excluded=["ABG_Status", 0x3D0])
    names = {m.name for m in rb.messages}
    assert not names & {"VDM_Sensors", "VDM_Chassis", "LCC_Command", "ABG_Status", "BCM_Doors"}
    assert "ESC_Status" in names and "VDM" not in rb.nodes
    random_payloads = [r.frame.data for r in Restbus.from_database(db, BitTiming(500_000)).releases(50_000)]
    assert len(set(random_payloads)) > len(random_payloads) // 2
    worst = list(Restbus.from_database(db, BitTiming(500_000), payload="worst").releases(0))
    assert {r.length for r in worst} == {"worst"}


def test_bad_parameters(db) -> None:
    with pytest.raises(InputError, match="phasing"):
        Restbus.from_database(db, BitTiming(500_000), phasing="staggered")
    with pytest.raises(InputError, match="payload"):
        Restbus.from_database(db, BitTiming(500_000), payload="ones")
    with pytest.raises(InputError, match="jitter"):
        Restbus.from_database(db, BitTiming(500_000), jitter_s=0.02)  # longer than the 10 ms periods
    with pytest.raises(InputError, match="bit rate"):
        Restbus.from_database(db, BitTiming(-1))


def test_three_message_example_through_the_restbus() -> None:
    bitrate = 125_000
    msgs = [
        PeriodicMessage(name, name, ident, False, 7, Fraction(period_ms, 1000) * bitrate)
        for name, ident, period_ms in [
            ("A", 0x10, Fraction(5, 2)),
            ("B", 0x20, Fraction(7, 2)),
            ("C", 0x30, Fraction(7, 2)),
        ]
    ]
    worst = worst_observed(bitrate, Restbus(msgs, payload="worst"), 20 * bitrate // 1000)
    specs = [MessageSpec(m.name, m.can_id, False, 7, m.period / bitrate) for m in msgs]
    bound = {r.name: r.wcrt_s for r in analyze(specs, bitrate).results}
    assert worst["C"] == bound["C"] == Fraction(35, 10_000)
    assert all(worst[n] <= bound[n] for n in bound)


@pytest.mark.parametrize(
    "bitrate, phasing, payload, jitter_s",
    [(125_000, "synchronous", "worst", 0.0), (125_000, "random", "random", 0.0), (250_000, "random", "random", 0.002)],
)
def test_simulated_maximum_never_exceeds_the_bound(db, bitrate, phasing, payload, jitter_s) -> None:
    report = analyze(specs_from_database(db, jitter_s=jitter_s), bitrate)
    assert report.schedulable  # 125 kbit/s: utilisation 0.81
    rb = Restbus.from_database(db, BitTiming(bitrate), phasing=phasing, payload=payload, seed=7, jitter_s=jitter_s)
    worst = worst_observed(bitrate, rb, 10 * bitrate)
    assert set(worst) == {r.name for r in report.results}
    for r in report.results:
        assert worst[r.name] <= r.wcrt_s, r.name
    if phasing == "synchronous":  # the critical instant: the lowest priority meets its bound exactly
        lowest = report.results[-1]
        assert worst[lowest.name] == lowest.wcrt_s
