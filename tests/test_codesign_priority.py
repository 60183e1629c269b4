"""Audsley's optimal priority assignment against a brute-force search over every order."""

import itertools
import random
from fractions import Fraction

import cantools
import pytest

from canhil.bus.frame import arbitration_key
from canhil.bus.rta import MessageSpec, analyze, specs_from_database
from canhil.codesign import priority

SMALL_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B C
BO_ 256 Fast: 8 A
BO_ 512 Slow: 8 B
BO_ 768 Mid: 4 C
BO_ 1024 Tight: 8 A
BO_ 2566844705 Ext: 8 C
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "GenMsgDeadline" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "GenMsgDeadline" 0;
BA_ "GenMsgCycleTime" BO_ 256 5;
BA_ "GenMsgCycleTime" BO_ 512 50;
BA_ "GenMsgCycleTime" BO_ 768 10;
BA_ "GenMsgCycleTime" BO_ 1024 20;
BA_ "GenMsgCycleTime" BO_ 2566844705 100;
BA_ "GenMsgDeadline" BO_ 1024 3;
BA_ "GenMsgDeadline" BO_ 2566844705 6;
"""


def brute_force(specs, bitrate):
    """Every feasible order (highest first)."""
    names = [s.name for s in specs]
    return [order for order in itertools.permutations(names) if priority.meets_deadlines(specs, order, bitrate)]


def test_small_dbc_needs_reordering_and_audsley_finds_a_feasible_order(tmp_path):
    db = cantools.database.load_string(SMALL_DBC, "dbc")
    specs = specs_from_database(db)
    bitrate = 125_000
    assert not analyze(specs, bitrate).schedulable  # the DBC's own order misses Tight's 3 ms deadline
    feasible = brute_force(specs, bitrate)
    assert feasible
    a = priority.assign(specs, bitrate)
    assert a is not None and a.report.schedulable
    assert a.order in feasible
    assert "Tight" in a.changed
    # the new identifiers realise the order: arbitration keys increase along it
    keys = [arbitration_key(*a.ids[n]) for n in a.order]
    assert keys == sorted(keys)


@pytest.mark.parametrize("seed", range(30))
def test_audsley_agrees_with_brute_force_on_random_sets(seed):
    rng = random.Random(seed)
    n = rng.randint(3, 5)
    specs = []
    for i in range(n):
        period = Fraction(rng.choice((2, 3, 5, 7, 10, 20)), 1000)
        deadline = period * Fraction(rng.randint(2, 10), 10)
        ext = rng.random() < 0.2
        specs.append(MessageSpec(f"m{i}", rng.randrange(1, 1 << (29 if ext else 11)), ext, rng.randint(0, 8),
                                 period, deadline, Fraction(rng.choice((0, 0, 200)), 1_000_000)))
    if len({arbitration_key(s.frame_id, s.extended) for s in specs}) < n:
        pytest.skip("identifier collision in the random set")
    bitrate = 250_000
    feasible = brute_force(specs, bitrate)
    order = priority.optimal_order(specs, bitrate)
    assert (order is not None) == bool(feasible)
    if order is not None:
        assert tuple(order) in feasible


def test_audsley_keeps_the_original_order_when_it_is_feasible():
    specs = [MessageSpec(f"m{i}", 0x100 + i, False, 8, Fraction(10, 1000)) for i in range(5)]
    a = priority.assign(specs, 500_000)
    assert a is not None and a.changed == {}
    assert a.order == tuple(f"m{i}" for i in range(5))


def test_moved_message_gets_a_free_identifier_between_its_neighbours():
    specs = [MessageSpec("a", 0x100, False, 8, Fraction(10, 1000)),
             MessageSpec("b", 0x200, False, 8, Fraction(10, 1000)),
             MessageSpec("c", 0x300, False, 8, Fraction(10, 1000))]
    ids = priority.identifiers(specs, ("a", "c", "b"))
    assert ids["a"] == (0x100, False) and ids["b"] == (0x200, False)
    assert 0x100 < ids["c"][0] < 0x200
