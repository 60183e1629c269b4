"""Frame bits on the wire: the published vectors, properties over random frames, candump syntax."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from canhil.bus.frame import (
    EFF_MASK,
    SFF_MASK,
    Frame,
    arbitration_key,
    crc15,
    exact_bits,
    frame_length,
    unstuffed_bits,
    wire_bits,
    worst_bits,
)
from canhil.errors import InputError


@pytest.mark.parametrize(
    "text, exact, worst, unstuffed",
    [
        ("044#2A366C2BBA", 90, 105, 87),
        ("555#CCCCCCCCCCCCCCCC", 112, 135, 111),
    ],
)
def test_published_vectors(text: str, exact: int, worst: int, unstuffed: int) -> None:
    frame = Frame.parse(text)
    assert (exact_bits(frame), worst_bits(frame), unstuffed_bits(frame)) == (exact, worst, unstuffed)
    assert len(wire_bits(frame)) == exact


def test_crc15_check_value() -> None:
    # CRC-15/CAN of the ASCII string "123456789" is 0x059E (catalogue check value).
    bits = [(b >> i) & 1 for b in b"123456789" for i in range(7, -1, -1)]
    assert crc15(bits) == 0x059E


def test_remote_frame_has_no_data_field_whatever_its_dlc() -> None:
    r0, r8 = Frame.parse("123#R"), Frame.parse("123#R8")
    assert r8.dlc == 8 and r8.data == b""
    assert unstuffed_bits(r0) == unstuffed_bits(r8) == 47
    assert worst_bits(r8) == 55
    assert worst_bits(Frame.parse("12345678#R3")) == 80


def test_stuffing_never_leaves_six_equal_bits() -> None:
    frame = Frame(0, bytes(8))
    stuffed_region = wire_bits(frame)[: exact_bits(frame) - 13]
    assert "000000" not in stuffed_region and "111111" not in stuffed_region


frames = st.one_of(
    st.builds(
        lambda ext, ident, data: Frame(ident & (EFF_MASK if ext else SFF_MASK), data, ext),
        st.booleans(),
        st.integers(0, EFF_MASK),
        st.binary(max_size=8),
    ),
    st.builds(
        lambda ext, ident, dlc: Frame(ident & (EFF_MASK if ext else SFF_MASK), b"", ext, True, dlc),
        st.booleans(),
        st.integers(0, EFF_MASK),
        st.integers(0, 15),
    ),
)


@given(frames)
def test_exact_between_unstuffed_and_worst(frame: Frame) -> None:
    assert unstuffed_bits(frame) <= exact_bits(frame) <= worst_bits(frame)


def reference_wire_bits(frame: Frame) -> str:
    """An independent, plain construction of the frame on the wire (ISO 11898-1), to check the compiled one."""

    def field(value: int, width: int) -> list[int]:
        return [(value >> i) & 1 for i in range(width - 1, -1, -1)]

    rtr = int(frame.remote)
    if frame.extended:
        head = [0] + field(frame.can_id >> 18, 11) + [1, 1] + field(frame.can_id & 0x3FFFF, 18) + [rtr, 0, 0]
    else:
        head = [0] + field(frame.can_id, 11) + [rtr, 0, 0]
    bits = head + field(frame.dlc, 4) + [b for byte in frame.data for b in field(byte, 8)]
    crc = 0
    for bit in bits:
        crc = ((crc << 1) & 0x7FFF) ^ (0x4599 if bit ^ (crc >> 14) else 0)
    stuffed, last, run = [], None, 0
    for bit in bits + field(crc, 15):
        stuffed.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            stuffed.append(1 - bit)
            last, run = 1 - bit, 1
    return "".join(map(str, stuffed)) + "1011111111111"  # CRC and ACK delimiters, ACK slot, EOF, intermission


@given(frames)
def test_compiled_bits_match_a_plain_reference(frame: Frame) -> None:
    reference = reference_wire_bits(frame)
    assert wire_bits(frame) == reference
    assert exact_bits(frame) == len(reference)
    assert frame_length(frame.can_id, frame.extended, frame.remote, frame.dlc, frame.data) == len(reference)


@given(frames)
def test_candump_round_trip(frame: Frame) -> None:
    assert Frame.parse(frame.candump()) == frame


def test_parse_forms() -> None:
    assert Frame.parse("1F334455#11.22") == Frame(0x1F334455, b"\x11\x22", extended=True)
    assert Frame.parse("123#r7") == Frame(0x123, remote=True, dlc=7)
    assert Frame.parse("7FF#0011223344556677_F").dlc == 15
    assert Frame.parse("00000123#").extended and Frame.parse("123#").data == b""
    assert Frame(0x44, b"\x2a").candump() == "044#2A"
    assert Frame(0x44, remote=True, dlc=0).candump() == "044#R"


@pytest.mark.parametrize(
    "text",
    [
        "",
        "123",
        "12#00",
        "1234#00",
        "800#00",
        "123#0",
        "123#001122334455667788",
        "123#00..11",
        "123#00 11",
        "123#R9",
        "123#00_9",
        "123##1DEAD",
        "20000123#0011223344556677",
        "xyz#00",
        "123#R7_9",
        "123#0011_",
    ],
)
def test_parse_rejects_bad_text_with_a_message_naming_it(text: str) -> None:
    with pytest.raises(InputError) as caught:
        Frame.parse(text)
    assert repr(text) in str(caught.value)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(can_id=0x800),
        dict(can_id=-1),
        dict(can_id=0x20000000, extended=True),
        dict(can_id=1, data=bytes(9)),
        dict(can_id=1, data=b"\x01", remote=True),
        dict(can_id=1, data=b"\x01", dlc=2),
        dict(can_id=1, dlc=16, remote=True),
    ],
)
def test_frame_validation(kwargs: dict) -> None:
    with pytest.raises(InputError):
        Frame(**kwargs)


def test_arbitration_key_order() -> None:
    std_data = arbitration_key(0x123)
    std_remote = arbitration_key(0x123, remote=True)
    ext_same_base = arbitration_key(0x123 << 18, extended=True)
    ext_remote = arbitration_key(0x123 << 18, extended=True, remote=True)
    assert std_data < std_remote < ext_same_base < ext_remote < arbitration_key(0x124)
    assert arbitration_key(0x122 << 18 | 0x3FFFF, extended=True) < std_data


def test_with_data_is_the_same_as_a_new_frame() -> None:
    frame = Frame(0x123, bytes(3), extended=True)
    assert frame.with_data(b"abc") == Frame(0x123, b"abc", extended=True)
    assert frame.with_data(b"abcd") == Frame(0x123, b"abcd", extended=True)  # other length: validated anew
    with pytest.raises(InputError):
        frame.with_data(bytes(9))
