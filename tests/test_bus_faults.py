"""Error frames, retransmission, fault confinement (TEC/REC, error-passive, bus-off and recovery)."""

from __future__ import annotations

import pytest

from canhil.bus.engine import BusEngine, ErrorFrame, FrameRecord
from canhil.bus.faults import FaultModel
from canhil.bus.frame import Frame, exact_bits
from canhil.bus.restbus import PeriodicMessage, Restbus
from canhil.bus.session import BusSession
from canhil.bus.units import BitTiming
from canhil.errors import InputError

FRAME = Frame(0x100, bytes(8))


def run_all(engine: BusEngine) -> list[FrameRecord]:
    out: list[FrameRecord] = []
    while (t := engine.next_event_time()) is not None:
        out += engine.advance(t)
    return out


def engine_with(faults: FaultModel, *nodes: str, errors: list | None = None) -> BusEngine:
    engine = BusEngine(BitTiming(500_000), faults=faults, on_error=None if errors is None else errors.append)
    for n in nodes:
        engine.add_node(n)
    return engine


def test_aimed_error_costs_an_error_frame_and_a_retransmission() -> None:
    faults = FaultModel(flag_bits=6)
    faults.aim(0x100, count=1)
    errors: list[ErrorFrame] = []
    engine = engine_with(faults, "tx", "rx", errors=errors)
    rec = engine.queue("tx", FRAME, 0)
    assert engine.next_event_time() == exact_bits(FRAME) - 10 + 6 + 8 + 3  # flag from the first EOF bit
    run_all(engine)
    (err,) = errors
    wasted = exact_bits(FRAME) - 10 + 6 + 8 + 3
    assert (err.start, err.bit, err.end, err.node) == (0, exact_bits(FRAME) - 11, wasted, "tx")
    assert (rec.retries, rec.start, rec.end) == (1, wasted, wasted + exact_bits(FRAME))
    # +8 for the transmitter, +1 for the receiver, then -1 each for the successful retransmission
    assert engine.node_state("tx").tec == 7 and engine.node_state("rx").rec == 0
    assert engine.error_frames == 1


def test_error_at_a_chosen_bit_and_flag_superposition() -> None:
    faults = FaultModel(flag_bits=12)
    faults.aim(0x100, bit=20)
    engine = engine_with(faults, "tx")
    rec = engine.queue("tx", FRAME, 0)
    run_all(engine)
    assert rec.start == 21 + 12 + 8 + 3


def test_random_bit_errors_are_seeded_and_lengthen_response_times() -> None:
    def mean_response(ber: float, seed: int) -> tuple[float, int]:
        msgs = [PeriodicMessage(f"m{i}", f"n{i}", 0x100 + i, False, 8, 2000 + 100 * i) for i in range(6)]
        bus = BusSession(BitTiming(500_000), restbus=Restbus(msgs, seed=1), faults=FaultModel(ber, seed=seed))
        recs = list(bus.run(2_000_000))
        return sum(r.response for r in recs) / len(recs), bus.engine.error_frames

    clean, no_errors = mean_response(0.0, 1)
    noisy, n_errors = mean_response(1e-4, 1)
    assert no_errors == 0 and n_errors > 10 and noisy > clean
    assert mean_response(1e-4, 1) == (noisy, n_errors)
    assert mean_response(1e-4, 2)[1] != n_errors


def test_error_passive_transmitter_suspends_eight_bits() -> None:
    faults = FaultModel()
    faults.aim(0x100, count=17)  # TEC 136, and 135 after the success: error-passive
    engine = engine_with(faults, "tx", "other")
    first = engine.queue("tx", FRAME, 0)
    run_all(engine)
    assert engine.node_state("tx").state == "error-passive" and first.retries == 17
    t = first.end
    again = engine.queue("tx", Frame(0x001), t)  # higher priority, but tx must wait 8 bits after its frame
    other = engine.queue("other", Frame(0x700), t + 2)
    run_all(engine)
    assert other.start == t + 2 and again.start == other.end


def test_bus_off_loses_queued_frames_and_recovers_after_128_x_11_recessive_bits() -> None:
    faults = FaultModel()
    faults.aim(0x100, count=32, node="tx")
    engine = engine_with(faults, "tx", "rx")
    doomed = engine.queue("tx", FRAME, 0)
    behind = engine.queue("tx", Frame(0x200, b"\x01"), 1)
    done = []
    while engine.node_state("tx").state != "bus-off":
        done += engine.advance(engine.next_event_time())
    assert doomed.lost and behind.lost and doomed.retries == 32 and {id(r) for r in done} == {id(doomed), id(behind)}
    assert engine.node_state("tx").tec >= 256
    went_off = doomed.end
    recovery = went_off - 11 + 128 * 11  # the error frame's delimiter + intermission start the first sequence
    assert engine.next_event_time() == recovery
    lost_meanwhile = engine.queue("tx", FRAME, recovery - 1)
    assert engine.advance(recovery - 1) == [lost_meanwhile] and lost_meanwhile.lost
    assert engine.node_state("tx").state == "bus-off"
    engine.advance(recovery)
    assert engine.node_state("tx") == type(engine.node_state("tx"))(0, 0, "error-active")
    ok = engine.queue("tx", Frame(0x300), recovery)
    run_all(engine)
    assert not ok.lost and ok.start == recovery


def test_traffic_delays_bus_off_recovery() -> None:
    faults = FaultModel()
    faults.aim(0x100, count=32, node="tx")
    engine = engine_with(faults, "tx", "chatty")
    engine.queue("tx", FRAME, 0)
    while engine.node_state("tx").state != "bus-off":
        engine.advance(engine.next_event_time())
    idle = engine.next_event_time() - 128 * 11 + 11  # the instant the bus went idle
    frames = [engine.queue("chatty", Frame(0x400, bytes(8)), idle) for _ in range(40)]
    while not frames[-1].end:
        engine.advance(engine.next_event_time())
    # Back-to-back frames: each is preceded by exactly one run of 11 recessive bits, so 40 of 128 are seen.
    assert engine.node_state("tx").state == "bus-off"
    last_end = frames[-1].end
    assert engine.next_event_time() == last_end - 11 + 11 * (128 - 40)
    run_all(engine)
    assert engine.node_state("tx").state == "error-active"


def test_one_shot_mode_gives_up_after_the_first_error() -> None:
    faults = FaultModel()
    faults.aim(0x100, count=1)
    engine = BusEngine(BitTiming(500_000), faults=faults)
    engine.add_node("tx", retry_limit=0)
    rec = engine.queue("tx", FRAME, 0)
    nxt = engine.queue("tx", Frame(0x200), 0)
    out = run_all(engine)
    assert out[0] is rec and rec.lost and rec.retries == 1 and not nxt.lost


@pytest.mark.parametrize("kwargs", [dict(bit_error_rate=-0.1), dict(bit_error_rate=1.5), dict(flag_bits=5)])
def test_fault_model_validation(kwargs: dict) -> None:
    with pytest.raises(InputError):
        FaultModel(**kwargs)
