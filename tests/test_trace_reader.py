"""Tolerant log reading: every candump -L variant, bad lines counted with reasons, python-can formats."""

from __future__ import annotations

import datetime

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canhil.errors import FileAccessError
from canhil.trace.candump import BadLine, parse_line
from canhil.trace.reader import LogReader


@pytest.mark.parametrize(("text", "expected"), [
    ("(1436509052.249713) vcan0 044#2A366C2BBA", dict(can_id=0x44, extended=False, data=bytes.fromhex("2A366C2BBA"))),
    ("(1.5) can0 1F334455#11", dict(can_id=0x1F334455, extended=True, data=b"\x11")),
    ("(1.5) can0 123#11.22.33", dict(can_id=0x123, data=b"\x11\x22\x33")),
    ("(1.5) can0 123#1122334455667788_C", dict(data=bytes.fromhex("1122334455667788"), dlc=12)),
    ("(1.5) can0 123#R", dict(remote=True, data=b"", dlc=0)),
    ("(1.5) can0 123#R7", dict(remote=True, dlc=7)),
    ("(1.5) can0 123#R8_9", dict(remote=True, dlc=9)),
    ("(1.5) can0 123#11.22.33.44", dict(data=bytes.fromhex("11223344"))),
    ("(0000000001.500000) can0 123#", dict(data=b"")),
    ("(1.5) can0 123#1122\r", dict(data=bytes.fromhex("1122"))),  # a CRLF line end
    ("  vcan0  1F0   [8]  00 00 00 00 00 00 1B C1", dict(can_id=0x1F0, data=bytes.fromhex("0000000000001BC1"))),
    ("  vcan0  1F0   [2]  00 1B   '..'", dict(data=bytes.fromhex("001B"))),
    ("(1436509052.249713)  vcan0  12345678   [1]  AB", dict(can_id=0x12345678, extended=True, data=b"\xab")),
    ("(000.000123)  vcan0  0C8   [0]", dict(can_id=0xC8, data=b"")),
    ("(2020-12-19 12:04:45.485261)  vcan0  0C8   [1]  F0", dict(can_id=0xC8, data=b"\xf0")),
    ("  vcan0  123   [4]  remote request", dict(remote=True, dlc=4)),
    ("  vcan0  20000004   [8]  00 00 00 00 00 00 00 00   ERRORFRAME", dict(error=True, can_id=4)),
    ("(1.5)  vcan0  TX - -  123   [1]  11", dict(direction="T", data=b"\x11")),
    ("(1.5) can0 123##1112233", dict(fd_flags=1, data=b"\x11\x22\x33")),
    ("(1.5) can0 123##F" + "AB" * 12, dict(fd_flags=15, data=b"\xab" * 12)),
    ("(1.5) can0 20000088#0000000000000000", dict(error=True, can_id=0x88, extended=False)),
    ("(1.5) can0 123#AABB R", dict(direction="R", remote=False, data=b"\xaa\xbb")),
    ("(1.5) can0 123#AABB T", dict(direction="T")),
    ("(1.5) can0 7ff#", dict(can_id=0x7FF, data=b"")),
])
def test_variants(text, expected):
    frame = parse_line(text + "\n", 7)
    stamp = text[text.index("(") + 1:text.index(")")] if text.startswith("(") else "0"
    local = datetime.datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S.%f").timestamp() if "-" in stamp else None
    assert frame.line == 7 and frame.timestamp == (float(stamp) if local is None else local)
    for key, value in expected.items():
        assert getattr(frame, key) == value, key


@pytest.mark.parametrize(("text", "reason"), [
    ("garbage", "expected '(timestamp) channel frame'"),
    ("1.5 can0 123#11", "expected '(timestamp) channel frame'"),
    ("this is garbage", "expected '(timestamp) channel frame'"),
    ("(abc) can0 123#11", "is not (seconds.fraction)"),
    ("(inf) can0 123#11", "is not (seconds.fraction)"),
    ("(-1.5) can0 123#11", "is not (seconds.fraction)"),
    ("(1e3) can0 123#11", "is not (seconds.fraction)"),
    ("(1.5e3) can0 123#11", "is not (seconds.fraction)"),
    ("(0.24_0912) can0 123#11", "is not (seconds.fraction)"),
    ("(15) can0 123#11", "is not (seconds.fraction)"),
    ("(" + "9" * 309 + ".0) can0 123#11", "more than 12 digits of seconds"),
    ("(1.000000) can0 #0011", "identifier before '#' is empty"),
    ("(1.5) can0 463#99.1.3.A9", "'.' that does not separate two whole bytes"),
    ("(1.5) can0 463#.11", "'.' that does not separate"),
    ("(1.5) can0 463#11.", "'.' that does not separate"),
    ("(1.5) can0 463#11..22", "'.' that does not separate"),
    ("(1.5) can0 123#R9", "is not 0..8 or 8_9..8_F"),
    ("(1.5) can0 123#11\r(1.6) can0 123#22", "control character 0x0D"),
    ("(1.5)\tcan0\x0b123#11", "control character 0x0B"),
    ("(1.5) can0 12311", "has no '#'"),
    ("(1.5) can0 123", "has no '#'"),
    ("(1.5) can0 12345678", "has no '#'"),
    ("(1.5) can0 12G#11", "not hexadecimal"),
    ("(1.5) can0 0x1#11", "not hexadecimal"),
    ("(1.5) can0 1234#11", "3 or 8 hex digits"),
    ("(1.5) can0 800#11", "exceeds 7FF"),
    ("(1.5) can0 40000000#11", "unknown flag bits"),
    ("(1.5) can0 123#123", "odd number of hex digits"),
    ("(1.5) can0 123#11ZZ", "non-hex"),
    ("(1.5) can0 123#112233445566778899", "at most 8"),
    ("(1.5) can0 123#1122_9", "needs 8 data bytes"),
    ("(1.5) can0 123#1122334455667788_5", "is not _9.._F"),
    ("(1.5) can0 123#R77", "is not 0..8 or 8_9..8_F"),
    ("(1.5) can0 123##", "flags nibble"),
    ("(1.5) can0 123##1" + "00" * 9, "not a CAN FD length"),
    ("(1.5) can0 20000088#00", "error frame carries 8"),
    ("(1.5) can0 123#11 X", "unexpected text"),
])
def test_bad_lines_say_why(text, reason):
    with pytest.raises(BadLine, match=reason.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        parse_line(text)


def test_bad_lines_are_counted_with_line_numbers_and_reading_goes_on(tmp_path):
    path = tmp_path / "mixed.log"
    path.write_bytes(b"(1.000000) can0 100#01\n"
                     b"this is not a frame\n"
                     b"\n"
                     b"(1.010000) can0 100#0\n"
                     b"\x00\xff\xfe binary \x89PNG\n"
                     b"(1.020000) can0 100#03\n")
    reader = LogReader(path)
    frames = list(reader)
    assert [f.data for f in frames] == [b"\x01", b"\x03"] and [f.line for f in frames] == [1, 6]
    report = reader.report
    assert (report.lines, report.frames, report.bad, report.truncated) == (6, 2, 3, False)
    assert [n for n, _, _ in report.examples] == [2, 4, 5]
    problems = report.problems()
    assert problems[0] == f"{path}:2: bad line (expected '(timestamp) channel frame'): 'this is not a frame'"
    assert problems[1].startswith(f"{path}:4: bad line (data has an odd number of hex digits)")
    assert "?" in problems[2]  # unprintable bytes are shown as '?', never raw


def test_truncated_last_line_is_reported(tmp_path):
    path = tmp_path / "cut.log"
    path.write_text("(1.000000) can0 100#01\n(1.010000) can0 100#02")
    reader = LogReader(path)
    assert len(list(reader)) == 2
    assert reader.report.truncated and "line 2 has no end of line" in reader.report.problems()[-1]
    path.write_text("(1.000000) can0 100#01\n(1.010000) can0 100#0")
    reader = LogReader(path)
    assert len(list(reader)) == 1 and reader.report.bad == 1 and reader.report.truncated


def test_empty_and_binary_files(tmp_path):
    empty = tmp_path / "empty.log"
    empty.write_text("")
    reader = LogReader(empty)
    assert list(reader) == [] and reader.report.problems() == [f"{empty}: empty log"]
    binary = tmp_path / "random.log"
    binary.write_bytes(bytes(range(256)) * 40)
    reader = LogReader(binary)
    assert list(reader) == []
    assert reader.report.bad >= 1 and "no frames in" in reader.report.problems()[-1]


def test_missing_log(tmp_path):
    with pytest.raises(FileAccessError, match="does not exist"):
        LogReader(tmp_path / "nope.log")
    with pytest.raises(FileAccessError, match="is a directory"):
        LogReader(tmp_path)


def messages():
    return [
        can.Message(timestamp=1.0, arbitration_id=0x1A1, is_extended_id=False, data=bytes(range(8))),
        can.Message(timestamp=1.25, arbitration_id=0x18FEF121, is_extended_id=True, data=b"\x01\x02"),
        can.Message(timestamp=1.5, arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=3),
    ]


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_python_can_formats(tmp_path, suffix):
    path = tmp_path / f"t{suffix}"
    with can.Logger(path) as writer:
        for m in messages():
            writer.on_message_received(m)
    frames = list(LogReader(path))
    assert [(f.can_id, f.extended, f.remote, f.data) for f in frames] == [
        (0x1A1, False, False, bytes(range(8))), (0x18FEF121, True, False, b"\x01\x02"), (0x123, False, True, b"")]
    assert frames[2].dlc == 3
    assert [f.timestamp - frames[0].timestamp for f in frames] == pytest.approx([0, 0.25, 0.5])


def write_blf(path, n=200):
    with can.Logger(path) as writer:
        for i in range(n):
            writer.on_message_received(can.Message(timestamp=i * 0.01, arbitration_id=0x100, data=bytes(8)))
    return path.read_bytes()


def test_cut_or_garbled_blf_is_reported_not_raised(tmp_path):
    path = tmp_path / "t.blf"
    raw = write_blf(path)
    path.write_bytes(raw[: len(raw) // 2])
    reader = LogReader(path)
    assert 0 < len(list(reader)) < 200
    assert reader.report.truncated and "its header declares" in reader.report.truncated_detail
    path.write_bytes(raw[:200] + b"\x55" * 40 + raw[240:])
    reader = LogReader(path)
    list(reader)
    assert reader.report.truncated and "python-can stopped after message" in reader.report.truncated_detail


def test_cut_asc_is_reported(tmp_path):
    path = tmp_path / "t.asc"
    with can.Logger(path) as writer:
        for m in messages():
            writer.on_message_received(m)
    text = path.read_text()
    path.write_text(text[: text.index("18FEF121") + 4])
    reader = LogReader(path)
    assert len(list(reader)) == 1 and reader.report.truncated


def test_line_numbers_run_on_across_chunks(tmp_path):
    from canhil.trace.reader import CHUNK_CHARS

    path = tmp_path / "long.log"
    good = "(1.000000) can0 100#0102030405060708\n"
    n = 3 * CHUNK_CHARS // len(good)
    lines = [good] * n
    bad = [7, n // 3, n // 3 + 1, n - 1]
    for number in bad:
        lines[number - 1] = "bad\n"
    path.write_text("".join(lines) + "(1.0) can0 100#01")
    reader = LogReader(path)
    frames = list(reader)
    assert len(frames) == n + 1 - len(bad) and frames[-1].line == n + 1 and frames[7].line == 9
    assert [number for number, _, _ in reader.report.examples] == bad
    assert (reader.report.lines, reader.report.truncated) == (n + 1, True)


_GOOD_FRAMES = st.builds(
    lambda ident, ext, data: (f"{ident & 0x1FFFFFFF:08X}" if ext else f"{ident & 0x7FF:03X}") + "#" + data.hex(),
    st.integers(0, 0x1FFFFFFF), st.booleans(), st.binary(max_size=8))
_GOOD_LINES = st.builds(lambda sec, usec, chan, frame: f"({sec}.{usec:06d}) {chan} {frame}\n",
                        st.integers(0, 10**10), st.integers(0, 999_999), st.sampled_from(["can0", "vcan1", "x"]),
                        _GOOD_FRAMES)
_ANY_LINES = st.one_of(
    st.text(st.characters(codec="ascii"), max_size=60),
    st.builds(lambda line, at, ch: line[:at % len(line)] + ch + line[at % len(line) + 1:],  # one character changed
              _GOOD_LINES, st.integers(0, 80), st.characters(codec="ascii")),
).map(lambda t: t.replace("\n", "") + "\n")


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.booleans(), _GOOD_LINES, _ANY_LINES), max_size=40))
def test_random_lines_never_crash_and_every_good_line_counts(tmp_path, lines):
    """Any ASCII line is a frame or a counted bad line with a reason; good lines all come out as frames."""
    text = [good if pick else junk for pick, good, junk in lines]
    path = tmp_path / "fuzz.log"
    path.write_text("".join(text))
    reader = LogReader(path)
    frames = list(reader)
    expected_good = sum(1 for pick, _, _ in lines if pick)
    blank = sum(1 for line in text if not line.strip())
    assert len(frames) >= expected_good
    assert len(frames) + reader.report.bad + blank == len(text) == reader.report.lines
    assert all(reason for _, reason, _ in reader.report.examples)
    good_numbers = {i for i, (pick, _, _) in enumerate(lines, 1) if pick}
    assert good_numbers <= {f.line for f in frames}
