"""``canhil bus frame|analyze|simulate``: JSON fields, tables, traces and one-line errors."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import can
import pytest

from canhil.cli import main

DBC = Path(__file__).parents[1] / "dbc" / "canhil.dbc"
OVERLOADED = """VERSION ""
NS_ :
BS_:
BU_: A
BO_ 1 Flood: 8 A
 SG_ x : 0|8@1+ (1,0) [0|255] "" A
BO_ 2 Flood2: 8 A
 SG_ y : 0|8@1+ (1,0) [0|255] "" A
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_ "GenMsgCycleTime" BO_ 1 1;
BA_ "GenMsgCycleTime" BO_ 2 1;
"""


def cli(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        rc = main(list(argv))
    except SystemExit as exc:  # argparse errors
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def cli_json(capsys, *argv: str) -> dict:
    rc, out, err = cli(capsys, *argv, "--json")
    assert rc == 0, err
    return json.loads(out)


def assert_one_line_error(rc: int, err: str, *needles: str) -> None:
    assert rc != 0 and err.count("\n") == 1 and "Traceback" not in err
    for needle in needles:
        assert needle in err


def test_frame_vectors(capsys) -> None:
    rows = cli_json(capsys, "bus", "frame", "044#2A366C2BBA", "555#CCCCCCCCCCCCCCCC", "123#R7")["frames"]
    assert [(r["exact_bits"], r["worst_bits"], r["unstuffed_bits"]) for r in rows[:2]] == [
        (90, 105, 87),
        (112, 135, 111),
    ]
    assert rows[2]["frame"] == "123#R7" and rows[2]["unstuffed_bits"] == 47
    rc, out, _ = cli(capsys, "bus", "frame", "044#2A366C2BBA")
    assert rc == 0 and out.split("\n")[0].split() == ["frame", "exact_bits", "worst_bits", "unstuffed_bits"]
    assert out.split("\n")[1].split() == ["044#2A366C2BBA", "90", "105", "87"]


def test_frame_bad_syntax(capsys) -> None:
    rc, _, err = cli(capsys, "bus", "frame", "044#2A366C2BBA", "44#2A")
    assert_one_line_error(rc, err, "'44#2A'")


def test_analyze_fields(capsys) -> None:
    report = cli_json(capsys, "bus", "analyze", str(DBC), "--bitrate", "500000", "--jitter-us", "100")
    assert 0 < report["utilization"] < 1 and report["schedulable"]
    first = report["messages"][0]
    for key in ["name", "frame_id", "extended", "dlc", "cycle_ms", "worst_bits", "wcrt_s", "schedulable"]:
        assert key in first
    ext = next(m for m in report["messages"] if m["extended"])
    assert ext["frame_id"] < 0x20000000 and ext["worst_bits"] == 80 + 10 * ext["dlc"]
    assert min(m["wcrt_s"] for m in report["messages"]) >= 100e-6  # own jitter is part of the response
    rc, out, _ = cli(capsys, "bus", "analyze", str(DBC), "--bitrate", "500000")
    assert rc == 0 and "utilization" in out and "wcrt_s" in out.split("\n")[0]


def test_analyze_overload_is_an_explicit_flag(capsys, tmp_path: Path) -> None:
    dbc = tmp_path / "flood.dbc"
    dbc.write_text(OVERLOADED)
    report = cli_json(capsys, "bus", "analyze", str(dbc), "--bitrate", "125000")
    assert not report["bounded"] and not report["schedulable"] and report["utilization"] > 1
    assert all(m["wcrt_s"] is None and m["schedulable"] is False for m in report["messages"])
    rc, out, _ = cli(capsys, "bus", "analyze", str(dbc), "--bitrate", "125000", "--check")
    assert rc == 1 and "unbounded" in out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["analyze", "{dbc}", "--bitrate", "0"], "--bitrate"),
        (["analyze", "{dbc}", "--bitrate", "-500000"], "--bitrate"),
        (["analyze", "{bad}", "--bitrate", "500000"], "bad.dbc:1"),
        (["analyze", "{missing}", "--bitrate", "500000"], "missing.dbc"),
        (["simulate", "{dbc}", "--bitrate", "500000", "--duration", "0"], "--duration"),
        (["simulate", "{dbc}", "--bitrate", "500000", "--duration", "1", "--bit-error-rate", "2"], "--bit-error-rate"),
        (["simulate", "{dbc}", "--bitrate", "500000", "--duration", "1", "--phasing", "late"], "--phasing"),
        (["simulate", "{dbc}", "--bitrate", "500000", "--duration", "1", "--trace", "{nodir}"], "cannot write"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line(capsys, tmp_path: Path, argv: list[str], needle: str) -> None:
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a DBC\n")
    paths = {
        "dbc": str(DBC),
        "bad": str(bad),
        "missing": str(tmp_path / "missing.dbc"),
        "nodir": str(tmp_path / "no" / "such" / "t.log"),
    }
    rc, _, err = cli(capsys, "bus", *[a.format(**paths) for a in argv])
    assert_one_line_error(rc, err, needle)


def test_simulate_stays_within_the_analysis_and_writes_a_candump_trace(capsys, tmp_path: Path) -> None:
    trace = tmp_path / "wire.log"
    args = ["--bitrate", "125000", "--duration", "5", "--phasing", "random", "--seed", "4"]
    sim = cli_json(capsys, "bus", "simulate", str(DBC), *args, "--trace", str(trace))
    bound = {
        m["name"]: m["wcrt_s"] for m in cli_json(capsys, "bus", "analyze", str(DBC), "--bitrate", "125000")["messages"]
    }
    assert {m["name"] for m in sim["messages"]} == set(bound)
    for m in sim["messages"]:
        assert m["count"] > 0 and m["lost"] == 0 and m["min_s"] <= m["mean_s"] <= m["p99_s"] <= m["max_s"]
        assert m["max_s"] <= bound[m["name"]] + 1e-12, m["name"]
    assert 0.5 < sim["bus_load"]["mean"] < 0.82 and sim["frames_per_s"]["error"] == 0
    lines = trace.read_text().splitlines()
    assert len(lines) == sum(m["count"] for m in sim["messages"])
    pattern = re.compile(r"\((\d+\.\d{6})\) can0 ([0-9A-F]{3}|[0-9A-F]{8})#([0-9A-F]{2})*")
    stamps = [float(pattern.fullmatch(line).group(1)) for line in lines]
    assert stamps == sorted(stamps) and stamps[-1] <= 5.0
    with can.CanutilsLogReader(trace) as reader:
        assert sum(1 for _ in reader) == len(lines)


def test_simulate_writes_python_can_formats_by_suffix(capsys, tmp_path: Path) -> None:
    args = ["bus", "simulate", str(DBC), "--bitrate", "500000", "--duration", "0.2", "--trace"]
    sim = cli_json(capsys, *args, str(tmp_path / "wire.asc"))
    cli_json(capsys, *args, str(tmp_path / "wire.log"))
    with can.ASCReader(tmp_path / "wire.asc") as asc, can.CanutilsLogReader(tmp_path / "wire.log") as log:
        frames = [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in asc]
        assert frames == [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in log]
    assert len(frames) == sum(m["count"] for m in sim["messages"]) > 100


def test_simulate_with_bit_errors_logs_error_frames_and_responds_later(capsys, tmp_path: Path) -> None:
    trace = tmp_path / "wire.log"
    args = ["--bitrate", "125000", "--duration", "3", "--seed", "1"]
    clean = cli_json(capsys, "bus", "simulate", str(DBC), *args)
    noisy = cli_json(capsys, "bus", "simulate", str(DBC), *args, "--bit-error-rate", "1e-4", "--trace", str(trace))
    assert noisy["error_frames"] > 0 and noisy["frames_per_s"]["error"] > 0
    assert noisy["bus_load"]["mean"] > clean["bus_load"]["mean"]
    assert sum(m["mean_s"] for m in noisy["messages"]) > sum(m["mean_s"] for m in clean["messages"])
    errors = [line for line in trace.read_text().splitlines() if " can0 2000" in line]
    assert len(errors) == noisy["error_frames"] and all(len(line.split("#")[1]) == 16 for line in errors)
    rc, out, _ = cli(capsys, "bus", "simulate", str(DBC), *args, "--bit-error-rate", "1e-4")
    assert rc == 0 and "bus load" in out and out.split("\n")[0].split()[:2] == ["name", "count"]


def test_analyze_says_what_each_message_was_analysed_as(capsys, tmp_path: Path) -> None:
    timing = Path(__file__).resolve().parent / "data" / "corpus" / "cantools" / "timing.dbc"
    report = cli_json(capsys, "bus", "analyze", str(timing), "--bitrate", "500000")
    assert [(m["name"], m["analysed_as"]) for m in report["messages"]] == [("Foo", "periodic")]
    assert report["blocking_only"] == ["Bar"] and report["messages"][0]["wcrt_s"] == pytest.approx(0.00054)
    rc, out, _ = cli(capsys, "bus", "analyze", str(timing), "--bitrate", "500000", "--sporadic-ms", "5")
    assert rc == 0 and "sporadic" in out and "blocking only" not in out
    nothing = tmp_path / "nothing.dbc"
    nothing.write_text(timing.read_text().replace('BA_ "GenMsgCycleTime" BO_ 1 200;', ""))
    rc, out, err = cli(capsys, "bus", "analyze", str(nothing), "--bitrate", "500000", "--check")
    assert_one_line_error(rc, err, "nothing to analyse")
    assert "schedulable" not in out


FD_DBC = """VERSION ""
BU_: A
BO_ 256 hi: 12 A
 SG_ x : 0|8@1+ (1,0) [0|255] "" A
BO_ 257 lo: 64 A
 SG_ y : 0|8@1+ (1,0) [0|255] "" A
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","reserved","reserved","reserved",\
"reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","StandardCAN_FD",\
"ExtendedCAN_FD";
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "GenMsgCycleTime" BO_ 256 10;
BA_ "GenMsgCycleTime" BO_ 257 10;
BA_ "VFrameFormat" BO_ 256 14;
BA_ "VFrameFormat" BO_ 257 14;
"""


def test_analyze_charges_fd_messages_at_the_data_bit_rate(capsys, tmp_path: Path) -> None:
    # hi: 12 bytes, worst 33 arbitration-phase + 154 data-phase bits; lo: 64 bytes, 33 + 679 (test_bus_canfd).
    # The lowest priority's WCRT is its own frame plus one of hi's: 66 + (679 + 154) / (data/arbitration rate).
    dbc = tmp_path / "fd.dbc"
    dbc.write_text(FD_DBC)
    for data_bitrate, ratio in ((None, 4), ("2000000", 4), ("5000000", 10)):
        extra = [] if data_bitrate is None else ["--data-bitrate", data_bitrate]
        report = cli_json(capsys, "bus", "analyze", str(dbc), "--bitrate", "500000", *extra)
        lo = next(m for m in report["messages"] if m["name"] == "lo")
        assert lo["wcrt_s"] == pytest.approx((66 + (679 + 154) / ratio) / 500_000, rel=1e-12)
    rc, _, err = cli(capsys, "bus", "analyze", str(dbc), "--bitrate", "500000", "--data-bitrate", "100000")
    assert_one_line_error(rc, err, "--data-bitrate 100000 is below --bitrate 500000")
    fast = cli_json(capsys, "bus", "analyze", str(dbc), "--bitrate", "4000000")  # the default follows a faster bus
    assert fast["data_bitrate"] == 4_000_000


def test_a_bus_simulate_process_exits_at_once_with_its_output_complete(tmp_path: Path) -> None:
    """``canhil bus`` skips the interpreter's teardown: its JSON and its trace must all be written first."""
    trace = tmp_path / "t.log"
    p = subprocess.run([sys.executable, "-m", "canhil", "bus", "simulate", str(DBC), "--bitrate", "500000",
                        "--duration", "1", "--json", "--trace", str(trace)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    counts = [m["count"] for m in json.loads(p.stdout)["messages"]]
    assert trace.read_text().count("\n") == sum(counts) > 100


def test_an_asc_trace_holds_the_emulated_end_of_frame_times(capsys, tmp_path: Path) -> None:
    """python-can reads back from ``--trace b.asc`` the times the candump trace of the same run holds, the
    first frame's end of frame among them (synchronous phasing: it started at 0 on an idle bus), rather than
    every time moved by the first one's."""
    from canhil.bus.frame import Frame, exact_bits

    args = ["bus", "simulate", str(DBC), "--bitrate", "500000", "--duration", "0.2", "--trace"]
    cli_json(capsys, *args, str(tmp_path / "wire.asc"))
    cli_json(capsys, *args, str(tmp_path / "wire.log"))
    with can.ASCReader(tmp_path / "wire.asc") as asc, can.CanutilsLogReader(tmp_path / "wire.log") as log:
        asc_times = [m.timestamp for m in asc]
        log_messages = list(log)
    assert len(asc_times) == len(log_messages) > 100
    assert asc_times == pytest.approx([m.timestamp for m in log_messages], abs=1e-6)  # both have 6 decimals
    first = log_messages[0]
    end_of_first = exact_bits(Frame(first.arbitration_id, bytes(first.data))) / 500_000
    assert asc_times[0] == pytest.approx(end_of_first, abs=1e-6) and asc_times[0] > 0


def test_analyze_of_a_dbc_without_messages_says_so_whatever_the_options(capsys, tmp_path: Path) -> None:
    empty = tmp_path / "empty.dbc"
    empty.write_text('VERSION ""\nBS_:\nBU_: A\n')
    for extra in ([], ["--sporadic-ms", "10"]):
        rc, _, err = cli(capsys, "bus", "analyze", str(empty), "--bitrate", "500000", *extra)
        assert_one_line_error(rc, err, "defines no messages")
        assert "--sporadic-ms" not in err
