"""Response-time analysis against known answers, jitter, deadlines from a DBC and overload."""

from __future__ import annotations

import time
from fractions import Fraction
from pathlib import Path

import cantools
import pytest

from canhil.bus.rta import BLOCKING, MessageSpec, analyze, specs_from_database
from canhil.errors import BusError, InputError

MS = Fraction(1, 1000)


def three_messages(jitter_s: Fraction = Fraction(0)) -> list[MessageSpec]:
    """Davis et al. 2007 example: three 1 ms frames (7 bytes at 125 kbit/s = 125 bits), T = 2.5/3.5/3.5 ms."""
    return [
        MessageSpec("A", 0x10, False, 7, Fraction(5, 2) * MS, jitter_s=jitter_s),
        MessageSpec("B", 0x20, False, 7, Fraction(7, 2) * MS, jitter_s=jitter_s),
        MessageSpec("C", 0x30, False, 7, Fraction(7, 2) * MS, jitter_s=jitter_s),
    ]


def test_revised_analysis_known_answer() -> None:
    report = analyze(three_messages(), 125_000)
    by_name = {r.name: r for r in report.results}
    assert [r.name for r in report.results] == ["A", "B", "C"]
    assert by_name["A"].wcrt_s == 2 * MS and by_name["B"].wcrt_s == 3 * MS
    assert by_name["C"].wcrt_s == Fraction(7, 2) * MS  # Tindell's q = 0 analysis would say 3.0 ms
    assert by_name["C"].instances == 2 and by_name["C"].busy_period_s == 7 * MS
    assert by_name["A"].blocking_s == MS and by_name["C"].blocking_s == 0
    assert report.utilization == Fraction(34, 35) and report.schedulable


def test_own_jitter_adds_to_the_response_time() -> None:
    base = analyze(three_messages(), 125_000).results
    jittered = analyze(three_messages(Fraction(1, 10) * MS), 125_000).results
    for a, b in zip(base, jittered, strict=True):
        assert b.wcrt_s >= a.wcrt_s + Fraction(1, 10) * MS


def test_two_messages_blocking_and_bit_time() -> None:
    specs = [MessageSpec("hi", 0x100, False, 8, 0.01), MessageSpec("lo", 0x101, False, 0, 0.01)]
    hi, lo = analyze(specs, 500_000).results
    assert hi.worst_bits == 135 and lo.worst_bits == 55
    assert hi.wcrt_s == Fraction(55 + 135, 500_000)  # blocked by the lower one already on the wire
    assert lo.wcrt_s == Fraction(135 + 55, 500_000)


def test_overload_is_flagged_not_iterated() -> None:
    specs = [MessageSpec(f"m{i}", i, False, 8, 0.0002) for i in range(1, 4)]  # 3 x 135 bits per 100 bits
    started = time.perf_counter()
    report = analyze(specs, 500_000)
    assert time.perf_counter() - started < 1.0
    assert not report.bounded and not report.schedulable and report.utilization > 1
    assert all(r.wcrt_s is None and not r.schedulable for r in report.results)


def test_missed_deadline_is_flagged() -> None:
    specs = [MessageSpec("a", 1, False, 8, 0.01), MessageSpec("b", 2, False, 8, 0.01, deadline_s=0.0003)]
    a, b = analyze(specs, 500_000).results
    assert a.schedulable and not b.schedulable and b.wcrt_s > b.deadline_s


def test_bad_input() -> None:
    with pytest.raises(InputError, match="bit rate"):
        analyze(three_messages(), 0)
    with pytest.raises(BusError, match="share an arbitration ID"):
        analyze([MessageSpec("a", 1, False, 1, 0.01), MessageSpec("b", 1, False, 2, 0.02)], 500_000)
    with pytest.raises(InputError, match="'z'"):
        analyze([MessageSpec("z", 1, False, 1, -0.01)], 500_000)


DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 256 Fast: 8 A
 SG_ x : 0|8@1+ (1,0) [0|255] "" B
BO_ 512 Slow: 2 B
 SG_ y : 0|8@1+ (1,0) [0|255] "" A
BO_ 2566844705 Ext: 8 B
 SG_ z : 0|8@1+ (1,0) [0|255] "" A
BO_ 768 Event: 1 A
 SG_ e : 0|8@1+ (1,0) [0|255] "" B
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "GenMsgDeadline" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "GenMsgDeadline" 0;
BA_ "GenMsgCycleTime" BO_ 256 10;
BA_ "GenMsgCycleTime" BO_ 512 100;
BA_ "GenMsgCycleTime" BO_ 2566844705 50;
BA_ "GenMsgDeadline" BO_ 512 5;
"""


def test_specs_from_a_dbc(tmp_path: Path) -> None:
    path = tmp_path / "t.dbc"
    path.write_text(DBC)
    db = cantools.database.load_file(path)
    specs = {s.name: s for s in specs_from_database(db, jitter_s=0.001)}
    assert specs.pop("Event").kind == BLOCKING and set(specs) == {"Fast", "Slow", "Ext"}
    assert specs["Slow"].deadline_s == Fraction(5, 1000) and specs["Fast"].deadline_s is None
    assert specs["Ext"].extended and specs["Ext"].frame_id == 0x18FEF121 and specs["Ext"].dlc == 8
    assert specs["Fast"].period_s == Fraction(1, 100) and specs["Fast"].jitter_s == 0.001
    report = analyze(list(specs.values()), 500_000)
    assert [r.name for r in report.results] == ["Fast", "Slow", "Ext"]
    assert report.results[1].deadline_s == Fraction(5, 1000)


TIMING_DBC = Path(__file__).resolve().parent / "data" / "corpus" / "cantools" / "timing.dbc"


def test_messages_without_cycle_time_still_block() -> None:
    """cantools' timing.dbc: Foo (ID 1, 8 bytes, 200 ms) and Bar (ID 2, 8 bytes, no cycle time).

    By hand: an 8-byte 11-bit frame is at worst 34 + 64 + 13 + floor(97 / 4) = 135 bits. Bar, lower priority,
    can have just started when Foo is queued: R(Foo) = B + C = 135 + 135 = 270 bits = 0.54 ms at 500 kbit/s
    (leaving Bar out gives 0.27 ms, an optimistic bound).
    """
    db = cantools.database.load_file(TIMING_DBC)
    report = analyze(specs_from_database(db), 500_000)
    foo, = report.results
    assert foo.name == "Foo" and foo.kind == "periodic" and foo.worst_bits == 135
    assert foo.blocking_s == Fraction(135, 500_000) and foo.wcrt_s == Fraction(540, 1_000_000)
    assert report.blocking_only == ("Bar",) and report.schedulable is True
    sporadic = analyze(specs_from_database(db, sporadic_s=Fraction(1, 1000)), 500_000)
    bar = sporadic.results[1]
    assert bar.kind == "sporadic" and bar.wcrt_s == Fraction(270, 500_000)  # Foo interferes once, no blocking


def test_blocking_only_above_makes_the_bound_a_lower_bound() -> None:
    specs = [MessageSpec("Event", 0x10, False, 8, None, kind="blocking"),
             MessageSpec("Ctrl", 0x20, False, 8, Fraction(1, 100))]
    report = analyze(specs, 500_000)
    ctrl, = report.results
    assert ctrl.assumes_no_interference_from == ("Event",) and ctrl.schedulable is None
    assert report.schedulable is None
