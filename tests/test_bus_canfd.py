"""CAN FD frame lengths (ISO 11898-1:2015) against frames written out by hand, bit by bit."""

from __future__ import annotations

from fractions import Fraction

import pytest
from hypothesis import given
from hypothesis import strategies as st

from canhil.bus.canfd import (
    FD_LENGTHS,
    FdFrame,
    crc_fd,
    duration,
    fd_length,
    phase_bits,
    stuff_count_bits,
    time_bits,
    unstuffed_phase_bits,
    wire_bits,
    worst_phase_bits,
)
from canhil.bus.engine import BusEngine
from canhil.bus.faults import FaultModel
from canhil.bus.frame import Frame, worst_bits
from canhil.bus.rta import MessageSpec, analyze
from canhil.bus.units import BitTiming
from canhil.errors import InputError


def _bits(text: bytes) -> list[int]:
    return [(b >> i) & 1 for b in text for i in range(7, -1, -1)]


def test_crc17_and_crc21_match_the_catalogue_check_values():
    # CRC catalogue (reveng) CRC-17/CAN-FD and CRC-21/CAN-FD: init 0, no reflection, over "123456789".
    assert crc_fd(_bits(b"123456789"), 17, register=0) == 0x04F03
    assert crc_fd(_bits(b"123456789"), 21, register=0) == 0x0ED841


def test_stuff_count_is_gray_coded_with_even_parity():
    assert [stuff_count_bits(n) for n in (0, 1, 2, 3, 7, 8, 11)] == [
        [0, 0, 0, 0],
        [0, 0, 1, 1],
        [0, 1, 1, 0],
        [0, 1, 0, 1],
        [1, 0, 0, 1],
        [0, 0, 0, 0],
        [0, 1, 0, 1],
    ]


def test_frame_a_id_000_one_zero_byte_by_hand():
    # 000##1 00: ID 0x000, BRS, ESI dominant, DLC 1, data 0x00. Unstuffed, numbered from SOF = b1:
    #   b1 SOF 0 | b2-b12 ID 00000000000 | b13 RRS 0 | b14 IDE 0 | b15 FDF 1 | b16 res 0 | b17 BRS 1
    #   b18 ESI 0 | b19-b22 DLC 0001 | b23-b30 data 00000000
    # Dynamic stuffing: b1-b5 = 00000 → stuff 1; b6-b10 = 00000 → stuff 1; b11-b14 = 0000, b15 = 1 ends the
    # run; b16..b22 = 0 1 0 0 0 0 1 (run of 4 zeros b18-b21); b23-b27 = 00000 → stuff 1; b28-b30 = 000.
    # 3 dynamic stuff bits: two before BRS (arbitration phase), one in the data phase.
    #   SC = Gray(3) = 010, parity 1 → 0101; CRC-17.
    # Arbitration phase: 17 + 2 stuff + 13 (CRC delimiter, ACK slot, ACK delimiter, EOF 7, IFS 3) = 32
    # Data phase: ESI + DLC + data = 13, + 1 stuff, + SC 4 + CRC 17 + 6 fixed stuff bits = 41
    frame = FdFrame(0x000, b"\x00")
    dynamic = "000001000001000010100001000001000"
    wire = wire_bits(frame)
    assert wire.startswith(dynamic + "1" + "0101" + "0")  # fixed stuff bits: 1 (after a 0), 0 (after SC's 1)
    assert phase_bits(frame) == (32, 41) and len(wire) == 73
    assert time_bits(frame, 500_000, 2_000_000) == Fraction(32) + Fraction(41, 4)


def test_frame_b_a_run_of_five_at_the_last_data_bit_gets_only_the_fixed_stuff_bit():
    # 555##1 60: ID 0x555 = 10101010101, DLC 1, data 0x60 = 01100000.
    #   SOF 0 | ID 1 0 1 0 1 0 1 0 1 0 1 | RRS 0 IDE 0 FDF 1 res 0 BRS 1 | ESI 0 DLC 0 0 0 1 | 0 1 1 0 0 0 0 0
    # Longest runs: ESI..DLC b18-b21 = 0000 (4); data b26-b30 = 00000 ends the data field: in classical CAN
    # a stuff bit would follow, in CAN FD only the fixed stuff bit (1) does. No dynamic stuff bits: SC 0000.
    # Arbitration phase 17 + 13 = 30; data phase 13 + 27 = 40.
    frame = FdFrame(0x555, b"\x60")
    dynamic = "010101010101001010000101100000"
    wire = wire_bits(frame)
    assert wire.startswith(dynamic + "1" + "0000" + "1")
    assert phase_bits(frame) == (30, 40) and len(wire) == 70


def test_frame_c_extended_id_twenty_bytes_crc21_by_hand():
    # 15555555##1 55×20: base ID 10101010101, SRR 1, IDE 1, ID extension 010101010101010101, RRS 0, FDF 1,
    # res 0, BRS 1 | ESI 0, DLC 11 = 1011 (20 bytes), data 01010101 × 20.
    # Longest run: SRR, IDE after the base ID's last 1 → 111 (3); DLC's 11 (2). No dynamic stuff bits.
    # 20 bytes → CRC-21: SC 4 + CRC 21 + 7 fixed stuff bits = 32.
    # Arbitration phase 36 + 13 = 49; data phase 5 + 160 + 32 = 197.
    frame = FdFrame(0x15555555, b"\x55" * 20, extended=True)
    dynamic = "01010101010111010101010101010101010101011" + "01010101" * 20
    wire = wire_bits(frame)
    assert wire.startswith(dynamic + "0" + "0000" + "1")
    assert phase_bits(frame) == (49, 197) and len(wire) == 246


def test_the_crc_field_carries_the_crc_over_the_stuffed_bits_and_the_stuff_count():
    frame = FdFrame(0x000, b"\x00")
    wire = wire_bits(frame)
    dynamic_len = 33  # 30 bits + 3 stuff bits
    fixed = wire[dynamic_len : dynamic_len + 27]
    crc_field = [int(b) for i, b in enumerate(fixed) if i % 5]  # drop the fixed stuff bits (every 5th)
    stuffed = [int(b) for b in wire[:dynamic_len]]
    assert crc_field[:4] == [0, 1, 0, 1]
    crc = int("".join(map(str, crc_field[4:])), 2)
    assert crc == crc_fd(stuffed + [0, 1, 0, 1], 17) and crc_fd(stuffed + [0, 1, 0, 1] + crc_field[4:], 17) == 0


def test_without_brs_everything_is_at_the_arbitration_rate():
    frame = FdFrame(0x1A1, bytes(12), brs=False)
    nominal, data = phase_bits(frame)
    assert data == 0 and nominal == len(wire_bits(frame))
    assert time_bits(frame, 500_000, 2_000_000) == nominal


def test_worst_case_of_the_secured_command_shape():
    # 11-bit, 12 bytes: stuffable 17 + 5 + 96 = 118 → at most ⌊116/4⌋ = 29 dynamic stuff bits, ⌊15/4⌋ = 3 of
    # them before BRS. Arbitration 17 + 3 + 13 = 33; data 101 + 26 + 27 = 154.
    assert worst_phase_bits(False, 12) == (33, 154)
    assert unstuffed_phase_bits(False, 12) == (30, 128)
    assert worst_phase_bits(False, 12, brs=False) == (187, 0)
    # at 500 kbit/s / 2 Mbit/s: 33 + 154/4 = 71.5 arbitration bit times, against 135 for classical 8 bytes
    assert worst_bits(Frame(0x1A1, bytes(8))) == 135


@given(
    st.booleans(),
    st.integers(0, 0x1FFFFFFF),
    st.sampled_from(FD_LENGTHS).flatmap(lambda n: st.binary(min_size=n, max_size=n)),
    st.booleans(),
)
def test_exact_lengths_lie_between_unstuffed_and_worst(extended, ident, data, brs):
    frame = FdFrame(ident if extended else ident & 0x7FF, data, extended, brs)
    exact = phase_bits(frame)
    low, high = unstuffed_phase_bits(extended, len(data), brs), worst_phase_bits(extended, len(data), brs)
    # the worst case bounds the bus time at any data/arbitration rate ratio (stuff bits counted slow first)
    assert low[0] <= exact[0] <= high[0] and low[1] <= exact[1] and sum(low) <= sum(exact) <= sum(high)
    for ratio in (1, 2, 4, 8):
        assert duration(exact, 1, ratio) <= duration(high, 1, ratio)
    assert sum(exact) == len(wire_bits(frame))


def test_bad_fd_frames_are_input_errors():
    with pytest.raises(InputError, match="data bytes"):
        FdFrame(0x100, bytes(9))
    with pytest.raises(InputError, match="11-bit"):
        FdFrame(0x800, b"")
    with pytest.raises(InputError, match="data bit rate"):
        time_bits(FdFrame(0x100, b""), 500_000, None)
    assert fd_length(9) == 12 and fd_length(12) == 12 and fd_length(0) == 0
    with pytest.raises(InputError):
        fd_length(65)


# -- the arbitration engine with CAN FD frames ------------------------------------------------------------
def _engine(**kw) -> BusEngine:
    engine = BusEngine(BitTiming(500_000, data_bitrate=2_000_000), **kw)
    for name in ("fd", "cc"):
        engine.add_node(name)
    return engine


def _run(engine: BusEngine) -> list:
    out = []
    while (t := engine.next_event_time()) is not None:
        out += engine.advance(t)
    return out


def test_the_engine_charges_fd_frames_their_two_phase_time_and_arbitrates_them_with_classical_ones():
    engine = _engine()
    fd = engine.queue("fd", FdFrame(0x000, b"\x00"), 0)
    cc = engine.queue("cc", Frame.parse("044#2A366C2BBA"), 0)
    assert _run(engine) == [fd, cc]
    assert fd.end == Fraction(32) + Fraction(41, 4) == Fraction(169, 4)  # frame A above
    assert (cc.start, cc.end) == (Fraction(169, 4), Fraction(169, 4) + 90)
    worst = engine.queue("fd", FdFrame(0x1A1, bytes(12)), 1000, length="worst")
    assert _run(engine) == [worst] and worst.bits == Fraction(143, 2)  # 33 + 154/4


def test_an_fd_frame_with_brs_needs_a_data_bit_rate_and_one_not_below_the_arbitration_rate():
    with pytest.raises(InputError, match="data bit rate"):
        _queue_on_classic_bus()
    slow = BusEngine(BitTiming(500_000, data_bitrate=250_000))  # classical frames fine, an FD data phase refused
    slow.add_node("a")
    slow.queue("a", Frame(0x100, b""), 0)
    with pytest.raises(InputError, match="below"):
        slow.queue("a", FdFrame(0x100, b""), 0)
    plain = BusEngine(BitTiming(500_000))
    plain.add_node("a")
    rec = plain.queue("a", FdFrame(0x100, b"", brs=False), 0)
    assert rec.bits == phase_bits(FdFrame(0x100, b"", brs=False))[0]


def _queue_on_classic_bus() -> None:
    engine = BusEngine(BitTiming(500_000))
    engine.add_node("a")
    engine.queue("a", FdFrame(0x100, b""), 0)


def test_aimed_errors_drive_an_fd_sender_bus_off_and_it_recovers_after_128_times_11_recessive_bits():
    faults = FaultModel()
    frame = FdFrame(0x1A1, bytes(12))
    faults.aim(0x1A1, count=32, node="fd")
    errors = []
    engine = _engine(faults=faults, on_error=errors.append)
    rec = engine.queue("fd", frame, 0)
    # each attempt: up to the ACK delimiter (length − 11 bits), then 1 + 6 + 8 + 3 bits; error-passive from
    # the 16th error (TEC 128): 8 bits of suspend transmission before each of the last 16
    attempt = time_bits(frame, 500_000, 2_000_000) - 11 + 1 + 6 + 8 + 3
    end = 32 * attempt + 16 * 8
    assert engine.advance(end) == [rec] and rec.lost and rec.end == end and len(errors) == 32
    assert engine.node_state("fd").state == "bus-off"
    # the error delimiter and intermission (8 + 3 recessive bits) are the first of the 128 sequences of 11
    engine.advance(rec.end + 127 * 11 - 1)
    assert engine.node_state("fd").state == "bus-off"
    engine.advance(rec.end + 127 * 11)
    assert engine.node_state("fd").state == "error-active"


# -- response-time analysis with CAN FD messages ------------------------------------------------------------
def test_rta_charges_fd_messages_their_worst_two_phase_time():
    # hi: 12 bytes → 33 + 154/4 = 143/2 bit times. lo: 64 bytes → stuffable 17 + 5 + 512 = 534, ⌊532/4⌋ = 133
    # stuff bits, 3 before BRS: 17 + 3 + 13 = 33 slow bits, 517 + 130 + 32 = 679 fast ones → 33 + 679/4 = 811/4.
    specs = [MessageSpec("hi", 0x100, False, 12, 0.01, fd=True), MessageSpec("lo", 0x101, False, 64, 0.01, fd=True)]
    hi, lo = analyze(specs, 500_000, 2_000_000).results
    assert hi.worst_bits == Fraction(143, 2) and lo.worst_bits == Fraction(811, 4)
    assert hi.wcrt_s == lo.wcrt_s == Fraction(811 + 286, 4) / 500_000
    with pytest.raises(InputError, match="data bit rate"):
        analyze(specs, 500_000)
    with pytest.raises(InputError, match="CAN FD length"):
        analyze([MessageSpec("x", 1, False, 9, 0.01, fd=True)], 500_000, 2_000_000)


def test_rta_and_the_engine_agree_on_the_revised_example_with_fd_frames():
    # Davis et al.'s three-message example with C = one 12-byte FD frame: T = 2.5 C, 3.5 C, 3.5 C; the lowest
    # priority message's response reaches 3.5 C in the analysis and in a synchronous-release simulation.
    c = Fraction(143, 2)
    periods = {"A": Fraction(5, 2) * c, "B": Fraction(7, 2) * c, "C": Fraction(7, 2) * c}
    ids = {"A": 0x10, "B": 0x20, "C": 0x30}
    specs = [MessageSpec(n, ids[n], False, 12, t / 500_000, fd=True) for n, t in periods.items()]
    report = analyze(specs, 500_000, 2_000_000)
    assert report.results[-1].wcrt_s == Fraction(7, 2) * c / 500_000
    engine = BusEngine(BitTiming(500_000, data_bitrate=2_000_000))
    for name in periods:
        engine.add_node(name)
    releases = sorted((k * t, n) for n, t in periods.items() for k in range(12))
    for at, name in releases:
        engine.queue(name, FdFrame(ids[name], bytes(12)), at, length="worst")
    worst: dict[str, Fraction] = {}
    for rec in _run(engine):
        worst[rec.node] = max(worst.get(rec.node, 0), rec.response)
    bound = {r.name: r.wcrt_s for r in report.results}
    assert engine.timing.to_seconds(worst["C"]) == bound["C"]  # no blocking for the lowest: the bound is reached
    assert all(engine.timing.to_seconds(worst[n]) <= bound[n] for n in "AB")  # the others' bound adds one blocking


def test_fd_frames_print_in_candump_fd_syntax():
    assert FdFrame(0x1A1, bytes(range(12))).candump() == "1A1##1000102030405060708090A0B"
    assert FdFrame(0x1ABCDEF, b"", extended=True, brs=False, esi=True).candump() == "01ABCDEF##2"


def test_bus_frame_reads_fd_frames_and_gives_both_phases(capsys):
    import json

    from canhil.cli import main

    assert main(["bus", "frame", "000##100", "15555555##1" + "55" * 20, "--json"]) == 0
    a, c = json.loads(capsys.readouterr().out)["frames"]
    assert a["exact_bits"] == 73 and a["phases"]["exact"] == [32, 41] and a["unstuffed_bits"] == 70
    assert c["phases"]["exact"] == [49, 197]
    assert main(["bus", "frame", "123##5AA"]) == 1 and "flags nibble" in capsys.readouterr().err
    assert FdFrame.parse("1A1##3" + "00." * 11 + "00") == FdFrame(0x1A1, bytes(12), brs=True, esi=True)
    with pytest.raises(InputError, match="data bytes"):
        FdFrame.parse("1A1##1" + "00" * 9)


def test_a_preset_at_another_bit_rate_keeps_its_data_phase_ratio():
    from canhil.bus.presets import get_preset

    loaded = get_preset("loaded")
    faster = loaded.with_bitrate(250_000)
    assert (faster.bitrate, faster.data_bitrate) == (250_000, 1_000_000)
    assert faster.restbus == loaded.restbus and faster.seed == loaded.seed
