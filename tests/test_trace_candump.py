"""candump -L writer: exact line format, readable unchanged by python-can, cantools and can-utils."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from canhil.bus.candump import CAN_ERR_BUSERROR, CAN_ERR_PROT, format_frame
from canhil.bus.tracelog import CandumpWriter
from canhil.codec import Contract
from canhil.errors import FileAccessError

REPO_DBC = Path(__file__).resolve().parents[1] / "dbc" / "canhil.dbc"


@dataclass(frozen=True)
class PlainFrame:  # the attributes of canhil.bus.frame.Frame, without its candump()
    can_id: int
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    dlc: int | None = None


def test_frame_text():
    assert format_frame(0x44, bytes.fromhex("2A366C2BBA")) == "044#2A366C2BBA"
    assert format_frame(0x1F334455, b"\x11", extended=True) == "1F334455#11"
    assert format_frame(0x123, remote=True) == "123#R"
    assert format_frame(0x123, remote=True, dlc=7) == "123#R7"
    assert format_frame(0x7FF, b"") == "7FF#"


def test_lines_are_candump_L(tmp_path):
    path = tmp_path / "t.log"
    with CandumpWriter(path) as w:
        w.write(1436509052.249713, PlainFrame(0x44, bytes.fromhex("2A366C2BBA")))
        w.write(0.0001234, PlainFrame(0x18FEF121, bytes(8), extended=True))
        w.write_error(0.5, class_bits=CAN_ERR_PROT | CAN_ERR_BUSERROR)
    assert path.read_text().splitlines() == [
        "(1436509052.249713) can0 044#2A366C2BBA",
        "(0.000123) can0 18FEF121#0000000000000000",
        "(0.500000) can0 20000088#0000000000000000",
    ]


def write_control_log(path: Path, n: int = 30) -> list[bytes]:
    contract = Contract.load(REPO_DBC)
    payloads = []
    tx = contract.command.sender()
    with CandumpWriter(path, channel="vcan0") as w:
        for i in range(n):
            values = {"FyfDemand": 10.0 * i, "SteerAngleCmd": 0.001 * i, "CtrlStatus": 1, "EchoSampleTime": i}
            data = contract.command.encode(values, counter=tx.next_counter())
            payloads.append(data)
            w.write(1.0 + 0.01 * i, PlainFrame(contract.command.frame_id, data))
        w.write(1.5, PlainFrame(0x123, remote=True))
        w.write_error(1.6)
    return payloads


def test_python_can_reads_it_unchanged(tmp_path):
    path = tmp_path / "t.log"
    payloads = write_control_log(path)
    messages = list(can.CanutilsLogReader(path))
    assert [bytes(m.data) for m in messages[:30]] == payloads
    assert messages[0].timestamp == pytest.approx(1.0) and messages[0].channel == "vcan0"
    assert messages[30].is_remote_frame and messages[30].arbitration_id == 0x123
    assert messages[31].is_error_frame


def test_cantools_decode_reads_it_unchanged(tmp_path):
    path = tmp_path / "t.log"
    write_control_log(path, n=3)
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(REPO_DBC)],
                         stdin=path.open(), capture_output=True, text=True, timeout=60, check=True).stdout
    lines = out.splitlines()
    assert lines[2].startswith("(1.020000) vcan0 1A1#") and ":: LCC_Command(" in lines[2]
    assert "FyfDemand: 20.0 N" in lines[2] and "CtrlStatus: ACTIVE" in lines[2]


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils not installed")
def test_log2asc_converts_it(tmp_path):
    path = tmp_path / "t.log"
    write_control_log(path, n=2)
    out = subprocess.run(["log2asc", "-I", str(path), "vcan0"], capture_output=True, text=True,
                         timeout=30).stdout
    assert out.count("1A1") == 2 and "Rx   d 8" in out


def test_flushes_without_close_so_a_killed_writer_keeps_its_lines(tmp_path):
    path = tmp_path / "t.log"
    w = CandumpWriter(path, flush_lines=10, flush_interval_s=0.1)
    for i in range(9):
        w.write(0.001 * i, PlainFrame(0x100, b"\x01"))
    assert path.read_text() == ""  # buffered: 9 lines within 10 ms of emulated time
    w.write(0.0095, PlainFrame(0x100, b"\x02"))
    assert len(path.read_text().splitlines()) == 10  # the 10th line writes the batch out
    w.write(0.05, PlainFrame(0x100, b"\x03"))
    w.write(0.2, PlainFrame(0x100, b"\x04"))  # 0.1 s of emulated time since the last write-out
    assert len(path.read_text().splitlines()) == 12
    w.write(0.21, PlainFrame(0x100, b"\x05"))
    w.flush()
    assert len(path.read_text().splitlines()) == 13
    w.close()


def test_unwritable_path_is_a_file_error(tmp_path):
    with pytest.raises(FileAccessError, match="cannot write trace"):
        CandumpWriter(tmp_path / "missing-dir" / "t.log")


def test_format_and_parse_are_inverse():
    from canhil.bus.candump import parse_frame
    from canhil.bus.frame import Frame

    texts = ["044#2A366C2BBA", "1F334455#11", "123#R", "123#R7", "123#R8_9", "123#1122334455667788_C",
             "123##1" + "AB" * 12, "20000088#0000000000000000", "7FF#"]
    for text in texts:
        f = parse_frame(text)
        assert format_frame(f.can_id, f.data, extended=f.extended, remote=f.remote, dlc=f.dlc, fd_flags=f.fd_flags,
                            error=f.error) == text
    assert Frame.parse("123#R8_9").candump() == "123#R8_9" and Frame(0x123, b"", remote=True, dlc=9).dlc == 9
    assert parse_frame("123#11.22.33") == parse_frame("123#112233")


def test_writer_is_a_python_can_listener_and_other_formats_by_suffix(tmp_path):
    from canhil.bus.frame import Frame
    from canhil.bus.tracelog import open_writer
    from canhil.trace.reader import LogReader

    path = tmp_path / "t.log"
    with CandumpWriter(path) as w:
        w(can.Message(timestamp=1.5, arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02"))
        w.on_message_received(can.Message(timestamp=1.6, arbitration_id=0x1, is_extended_id=False,
                                          is_remote_frame=True, dlc=3))
    assert path.read_text() == "(1.500000) can0 123#0102\n(1.600000) can0 001#R3\n"
    fed = tmp_path / "notifier.log"  # python-can's Notifier feeds it and stops it like its own writers
    with can.Bus(interface="virtual", channel="canhil-test-notifier", preserve_timestamps=True) as rx, \
            can.Bus(interface="virtual", channel="canhil-test-notifier", preserve_timestamps=True) as tx:
        w = CandumpWriter(fed)
        notifier = can.Notifier(rx, [w], timeout=0.01)
        tx.send(can.Message(timestamp=2.5, arbitration_id=0x7FF, is_extended_id=False, data=b"\xAA"))
        for _ in range(200):
            if w.lines:
                break
            time.sleep(0.01)
        notifier.stop()
    assert fed.read_text() == "(2.500000) can0 7FF#AA\n"
    for suffix in (".asc", ".blf"):
        other = tmp_path / f"t{suffix}"
        writer = open_writer(other)
        writer.write(2.0, Frame(0x1A0, bytes(range(8))))
        writer.write(2.001, Frame(0x18FEF121, b"\x07", extended=True))
        writer.write_error(2.002)
        writer.close()
        frames = list(LogReader(other))
        classes = CAN_ERR_PROT | CAN_ERR_BUSERROR if suffix == ".blf" else 0  # .asc keeps no error classes
        assert [(f.can_id, f.extended, f.data, f.error) for f in frames] == [
            (0x1A0, False, bytes(range(8)), False), (0x18FEF121, True, b"\x07", False),
            (classes, False, bytes(8), True)]
