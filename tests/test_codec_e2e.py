"""E2E Profile 1: CRC check values and the receiver's status/state machine."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from canhil.codec.e2e import (
    E2EReceiver,
    E2EState,
    E2EStatus,
    crc8_sae_j1850,
    crc_checker,
    crc_ok,
    p1_crc,
    protect,
)
from canhil.errors import InputError

DATA_ID = 0x0B11
MS = 1_000_000


def test_crc8_sae_j1850_check_value_and_chaining():
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"56789", crc8_sae_j1850(b"1234")) == 0x4B
    assert crc8_sae_j1850(b"") == 0x00


def test_p1_crc_is_the_raw_register_with_start_zero():
    # With Data ID 0 the two ID bytes leave a zero register unchanged, so P1 equals CRC-8 poly 0x1D, init 0,
    # no final XOR (catalogued as CRC-8/GSM-A, check value 0x37).
    assert p1_crc(0x0000, b"123456789") == 0x37


@given(st.integers(0, 0xFFFF), st.binary(min_size=0, max_size=7))
def test_p1_crc_equals_the_autosar_call_sequence(data_id, payload):
    # AUTOSAR E2E_P01: Crc_CalculateCRC8(low, 0xFF) → (high, crc) → (data, crc), then XOR 0xFF
    crc = crc8_sae_j1850(bytes([data_id & 0xFF]), 0xFF)
    crc = crc8_sae_j1850(bytes([data_id >> 8]), crc)
    crc = crc8_sae_j1850(payload, crc) ^ 0xFF
    assert p1_crc(data_id, payload) == crc


@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8))
def test_crc_checker_agrees_with_p1_crc(data_id, payload):
    good = bytes([p1_crc(data_id, payload[1:])]) + payload[1:]
    check = crc_checker(data_id)
    assert check(good) and crc_ok(data_id, good)
    assert not check(bytes([good[0] ^ 1]) + good[1:])


def test_p1_crc_depends_on_data_id():
    assert p1_crc(0x0B11, b"\x01" * 7) != p1_crc(0x0B12, b"\x01" * 7)
    with pytest.raises(InputError):
        p1_crc(0x10000, b"")


def frame(counter: int, body: bytes = b"\x00\x11\x22\x33\x44\x55\x66", data_id: int = DATA_ID) -> bytes:
    payload = bytearray(b"\x00" + body)
    protect(data_id, payload, counter)
    return bytes(payload)


def receiver(**kw) -> E2EReceiver:
    return E2EReceiver(DATA_ID, timeout_ns=30 * MS, **kw)


def feed(rx: E2EReceiver, counters, t0: int = 0) -> list[tuple[E2EStatus, bool]]:
    out = []
    for i, c in enumerate(counters):
        out.append((rx.check(frame(c), t0 + i * 10 * MS), rx.valid))
    return out


def test_usable_statuses():
    assert {s for s in E2EStatus if s.usable} == {E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL}


def test_start_up_needs_two_good_frames():
    rx = receiver()
    assert rx.state is E2EState.NODATA and not rx.valid
    assert feed(rx, [5, 6, 7]) == [(E2EStatus.INITIAL, False), (E2EStatus.OK, True), (E2EStatus.OK, True)]
    assert rx.state is E2EState.VALID


def test_counter_wraps_after_14():
    rx = receiver()
    results = feed(rx, [13, 14, 0, 1])
    assert [s for s, _ in results] == [E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK, E2EStatus.OK]


def test_repeated_counter_is_not_new_data():
    rx = receiver()
    feed(rx, [0, 1])
    assert rx.check(frame(1), 20 * MS) is E2EStatus.REPEATED
    assert not rx.valid
    assert rx.check(frame(2), 30 * MS) is E2EStatus.OK and rx.valid


def test_lost_frames_within_max_delta_are_usable_beyond_are_not():
    rx = receiver(max_delta=2)
    feed(rx, [0, 1])
    assert rx.check(frame(3), 30 * MS) is E2EStatus.OK_SOME_LOST and rx.valid
    assert rx.check(frame(7), 40 * MS) is E2EStatus.WRONG_SEQUENCE and not rx.valid
    strict = receiver(max_delta=1)
    feed(strict, [0, 1])
    assert strict.check(frame(3), 30 * MS) is E2EStatus.WRONG_SEQUENCE and not strict.valid


def test_profile_check_gives_the_statuses_of_check_without_the_state_machine():
    payloads = [frame(c) for c in (3, 4, 4, 6, 11, 12, 15, 0)] + [b"\x00" * 8, frame(1)[:7], frame(1)]
    full, bare = receiver(), receiver()
    assert [full.check(p, i * 10 * MS) for i, p in enumerate(payloads)] == [bare.profile_check(p) for p in payloads]
    assert bare.state is E2EState.NODATA  # untouched


def test_counter_15_is_never_valid():
    rx = receiver()
    feed(rx, [0, 1])
    assert rx.check(frame(15), 20 * MS) is E2EStatus.WRONG_SEQUENCE and not rx.valid


def test_bad_crc_and_wrong_length_are_never_valid():
    rx = receiver()
    feed(rx, [0, 1])
    good = bytearray(frame(2))
    good[5] ^= 0x10
    assert rx.check(bytes(good), 20 * MS) is E2EStatus.WRONG_CRC and not rx.valid
    assert rx.check(frame(3)[:7], 30 * MS) is E2EStatus.WRONG_LENGTH and not rx.valid
    assert rx.check(frame(2, data_id=0x0B12), 40 * MS) is E2EStatus.WRONG_CRC  # a frame meant for another ID


def test_too_many_errors_invalidate_until_the_window_is_clean():
    rx = receiver(window=4, min_ok=2, max_errors_valid=1)
    feed(rx, [0, 1])
    bad = b"\xFF" + frame(2)[1:]
    rx.check(bad, 20 * MS)
    assert rx.state is E2EState.VALID  # one error tolerated
    rx.check(bad, 30 * MS)
    assert rx.state is E2EState.INVALID
    results = feed(rx, [2, 3, 4, 5], t0=40 * MS)
    assert [v for _, v in results] == [False, False, False, True]  # both errors must leave the window of 4


def test_timeout_makes_data_unusable_until_resynchronised():
    rx = receiver()
    feed(rx, [0, 1])
    assert not rx.poll_timeout(10 * MS + 30 * MS)
    assert rx.poll_timeout(10 * MS + 30 * MS + 1)
    assert rx.status is E2EStatus.NO_NEW_DATA and not rx.valid and rx.state is E2EState.INVALID
    assert rx.check(frame(9), 100 * MS) is E2EStatus.INITIAL and not rx.valid
    assert rx.check(frame(10), 110 * MS) is E2EStatus.OK and rx.valid


def test_never_received_times_out_from_start():
    rx = E2EReceiver(DATA_ID, timeout_ns=30 * MS, start_ns=5 * MS)
    assert not rx.poll_timeout(35 * MS)
    assert rx.poll_timeout(36 * MS) and rx.state is E2EState.NODATA


@given(st.binary(min_size=7, max_size=7), st.integers(0, 14), st.integers(0, 63))
def test_any_single_bit_flip_is_caught(body, counter, bit):
    good = frame(counter, body)
    rx = receiver()
    assert rx.check(good, 0) is E2EStatus.INITIAL
    bad = bytearray(good)
    bad[bit // 8] ^= 1 << (bit % 8)
    assert rx.check(bytes(bad), MS) is E2EStatus.WRONG_CRC


def test_bad_options_are_rejected():
    with pytest.raises(InputError, match="max_delta"):
        E2EReceiver(DATA_ID, timeout_ns=1, max_delta=0)
    with pytest.raises(InputError, match="timeout"):
        E2EReceiver(DATA_ID, timeout_ns=0)
