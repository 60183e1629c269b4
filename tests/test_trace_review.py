"""Trace review against logs with known ground truth: delays, drops, corrupt frames, saturation, load."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from canhil.bus.frame import Frame, exact_bits
from canhil.cli import main
from canhil.codec import Contract, CtrlStatus, load_database, sample_time_ms
from canhil.trace.reader import LogReader
from canhil.trace.review import Limits, Reviewer

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "dbc" / "canhil.dbc"
HINF = REPO / "src" / "canhil" / "controllers" / "hinf.json"
BITRATE = 500_000
U_MAX = 1125.0


@dataclass
class Truth:
    delays: list[float] = field(default_factory=list)
    frames: list[tuple[float, Frame]] = field(default_factory=list)
    commands: int = 0
    saturated_times: list[float] = field(default_factory=list)
    fallback_times: list[float] = field(default_factory=list)


def build_log(path: Path, *, n: int = 200, epoch: float = 0.0, drop=(), corrupt=(), saturate=(), fallback=(),
              late=None, garbage: bool = True) -> Truth:
    """A log of n control periods (10 ms) with exact, known timing; returns what a review must find."""
    contract = Contract.load(DBC)
    late = late or {}
    truth = Truth()
    out: list[tuple[float, Frame]] = []
    tx = {c.name: c.sender() for c in (contract.sensors, contract.chassis, contract.command)}
    for k in range(n):
        t_s = k * 0.010
        st = sample_time_ms(round(t_s * 1e9))
        data = contract.sensors.encode({"YawRate": 0.01, "LatAccel": 0.2, "VehSpeed": 30.0,
                                        "SteerWheelReq": 0.001 * (k % 50), "SampleTime": st},
                                       counter=tx["VDM_Sensors"].next_counter())
        sensor = Frame(0x1A0, data)
        queued = 0.0004 if k % 3 else 0.0  # every third sensor frame finds the bus idle
        t_sensor = t_s + exact_bits(sensor) / BITRATE + queued
        out.append((t_sensor, sensor))
        chassis = contract.chassis.encode({"FyfActual": 50.0, "LatVelocity": 0.1, "SteerAngleActual": 0.002},
                                          counter=tx["VDM_Chassis"].next_counter())
        out.append((t_sensor + 0.0003, Frame(0x1A2, chassis)))
        out.append((t_s + 0.0052, Frame(0x0B0, bytes([k % 256, 1, 2, 3, 4, 5, 6, 7]))))
        if k % 10 == 0:
            out.append((t_s + 0.0071, Frame(0x18FEF121, bytes(8), extended=True)))
        delay = 0.002 + (k % 7) * 0.0005 + late.get(k, 0.0)
        fyf = U_MAX if k in saturate else 100.0 + k
        status = "FALLBACK" if k in fallback else ("SATURATED" if k in saturate else "ACTIVE")
        cmd = bytearray(contract.command.encode({"FyfDemand": fyf, "SteerAngleCmd": 0.0, "EchoSampleTime": st,
                                                 "CtrlStatus": CtrlStatus[status]},
                                                counter=tx["LCC_Command"].next_counter()))
        if k in drop:
            continue  # sent (the counter advanced) but never on the wire
        if k in corrupt:
            cmd[3] ^= 0x04
        else:
            truth.delays.append(delay)
            truth.commands += 1
            if k in saturate:
                truth.saturated_times.append(t_s + delay + epoch)
            if k in fallback:
                truth.fallback_times.append(t_s + delay + epoch)
        out.append((t_s + delay, Frame(0x1A1, bytes(cmd))))
    out.sort(key=lambda x: x[0])
    lines = [f"({t + epoch:.6f}) can0 {f.candump()}\n".encode() for t, f in out]
    if garbage:
        lines.insert(10, b"this line is garbage\n")
        lines.insert(20, b"(0.5) can0 1A1#123\n")
        lines.insert(30, b"\x00\xff\x89PNG\x1a\n")
    path.write_bytes(b"".join(lines))
    truth.frames = out
    return truth


def review(path: Path, **kw) -> dict:
    reviewer = Reviewer(load_database(DBC), **kw)
    reviewer.add_all(LogReader(path))
    return reviewer.result()


def message(result: dict, name: str) -> dict:
    return next(m for m in result["messages"] if m["name"] == name)


def test_loop_delay_matches_ground_truth(tmp_path):
    truth = build_log(tmp_path / "t.log", drop=(40, 41, 120), corrupt=(70, 71))
    r = review(tmp_path / "t.log")
    d = r["loop_delay_s"]
    expected = np.asarray(truth.delays)
    assert d["count"] == len(expected) and d["unmatched"] == 0
    assert d["min"] == pytest.approx(expected.min(), abs=1e-6)
    assert d["max"] == pytest.approx(expected.max(), abs=1e-6)
    # nearest rank, reported as ResponseStats reports it (never below, at most 0.1 % above): the vehicle's figures
    ranked = np.sort(expected)
    for key, p in (("median", 50), ("p99", 99)):
        true = ranked[math.ceil(p / 100 * len(ranked)) - 1]
        assert true - 1e-9 <= d[key] <= true * 1.001 + 1e-9
    assert sum(d["histogram"]["counts"]) == len(expected)
    assert r["time_base"] == "ecu" and r["clock_offset_s"] == 0.0


def test_drops_and_corruption_are_counted_by_kind(tmp_path):
    build_log(tmp_path / "t.log", drop=(40, 41, 120), corrupt=(70,))
    r = review(tmp_path / "t.log")
    cmd = message(r, "LCC_Command")
    assert cmd["count"] == 200 - 3
    # 40 and 41 lost: counter +3 (beyond max_delta 2); 70 corrupt, so 71 and (after 120) 121 come with +2
    assert cmd["e2e"] == {"WRONG_CRC": 1, "WRONG_SEQUENCE": 1, "OK_SOME_LOST": 2}
    assert cmd["gaps"] == 2 and cmd["period_mean_s"] == pytest.approx(199 * 0.010 / 196, rel=0.02)
    starts = [g["start"] for g in cmd["gap_episodes"]]
    assert starts[0] == pytest.approx(0.39 + 0.002 + (39 % 7) * 0.0005, abs=1e-6)
    sensors = message(r, "VDM_Sensors")
    assert sensors["count"] == 200 and sensors["gaps"] == 0 and sensors["e2e"] == {}
    assert sensors["period_mean_s"] == pytest.approx(0.010, abs=1e-5)
    # queuing 0, 0.4, 0.4 ms repeats, so periods are 10 ms + (0.4, 0, -0.4) ms (stuffing moves them by µs)
    assert sensors["period_jitter_s"] == pytest.approx(0.0004 * (2 / 3) ** 0.5, rel=0.05)


def test_timeout_and_repeated_counter(tmp_path):
    path = tmp_path / "t.log"
    build_log(path, garbage=False, drop=tuple(range(50, 60)))
    lines = path.read_text().splitlines(keepends=True)
    cmd_lines = [i for i, line in enumerate(lines) if " 1A1#" in line]
    i = cmd_lines[100]
    t = float(lines[i][1:lines[i].index(")")]) + 0.0001
    lines.insert(i + 1, f"({t:.6f}) can0 {lines[i].split()[2]}\n")  # the same frame again: repeated counter
    path.write_text("".join(lines))
    cmd = message(review(path), "LCC_Command")
    assert cmd["e2e"]["NO_NEW_DATA"] == 1  # 110 ms without a command: more than 3 cycles
    assert cmd["e2e"]["WRONG_SEQUENCE"] == 1  # the counter jumped by 11 over the outage
    assert cmd["e2e"]["REPEATED"] == 1


def test_epoch_timestamps_give_the_same_delays(tmp_path):
    epoch = 1_700_000_123.4567
    truth = build_log(tmp_path / "t.log", epoch=epoch, garbage=False)
    r = review(tmp_path / "t.log", bitrate=BITRATE)
    assert r["time_base"] == "epoch"
    d = r["loop_delay_s"]
    assert d["count"] == len(truth.delays)
    assert d["min"] == pytest.approx(min(truth.delays), abs=2e-6)
    assert d["max"] == pytest.approx(max(truth.delays), abs=2e-6)


def test_saturation_and_controller_states(tmp_path):
    truth = build_log(tmp_path / "t.log", saturate=range(100, 120), fallback=range(150, 160))
    r = review(tmp_path / "t.log", limits=Limits(u_max=U_MAX))
    s = r["saturation"]
    assert s["u_max_source"] == "controller file" and s["u_max"] == U_MAX
    assert s["fraction"] == pytest.approx(20 / truth.commands)
    assert s["episodes"] == [{"start": pytest.approx(truth.saturated_times[0], abs=1e-6),
                              "end": pytest.approx(truth.saturated_times[-1], abs=1e-6)}]
    fallback = [e for e in r["ctrl_status"]["episodes"] if e["status"] == "FALLBACK"]
    assert len(fallback) == 1 and fallback[0]["commands"] == 10
    assert fallback[0]["start"] == pytest.approx(truth.fallback_times[0], abs=1e-6)
    assert r["ctrl_status"]["counts"] == {"ACTIVE": 170, "SATURATED": 20, "FALLBACK": 10}
    without = review(tmp_path / "t.log")["saturation"]  # u_max from the DBC's range, never from the log
    assert without["u_max_source"] == "DBC range of FyfDemand" and without["u_max"] == 13107.2
    assert without["fraction"] == 0 and without["max_abs_fyf_demand"] == U_MAX


def test_saturation_without_any_limit_is_unknown(tmp_path):
    build_log(tmp_path / "t.log", saturate=range(100, 120))
    text = DBC.read_text().replace("(0.1,0) [-13107.2|13107.1]", "(0.1,0) [0|0]", 1)
    assert "[0|0]" in text.split("FyfDemand")[1].split("\n")[0]
    dbc = tmp_path / "norange.dbc"
    dbc.write_text(text)
    reviewer = Reviewer(load_database(dbc))
    reviewer.add_all(LogReader(tmp_path / "t.log"))
    s = reviewer.result()["saturation"]
    assert s["u_max"] is None and s["u_max_source"].startswith("unknown") and s["fraction"] is None
    assert s["episodes"] == [] and s["max_abs_fyf_demand"] == U_MAX


def test_bus_load_counts_exact_bits(tmp_path):
    truth = build_log(tmp_path / "t.log", garbage=False)
    r = review(tmp_path / "t.log", bitrate=BITRATE, window_s=0.1)
    load = r["bus_load"]
    total_bits = sum(exact_bits(f) for _, f in truth.frames)
    assert sum(w["bits"] for w in load["windows"]) == pytest.approx(total_bits, rel=1e-9)
    full = [w for w in load["windows"] if w["covered_s"] == pytest.approx(0.1)]
    assert all(w["load"] == pytest.approx(w["bits"] / (BITRATE * 0.1)) for w in full)
    first_start = truth.frames[0][0] - exact_bits(truth.frames[0][1]) / BITRATE
    assert load["mean"] == pytest.approx(total_bits / BITRATE / (truth.frames[-1][0] - first_start))
    assert 0 < load["mean"] <= load["peak"] < 1
    assert review(tmp_path / "t.log")["bus_load"] is None


def run_cli(args, capsys):
    code = main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_cli_review_verdict_and_exit_codes(tmp_path, capsys):
    log = tmp_path / "t.log"
    build_log(log, garbage=False)
    code, out, err = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--controller", str(HINF),
                              "--json", "--bitrate", "500000"], capsys)
    result = json.loads(out)
    assert code == 0 and result["verdict"]["passed"] and err == ""
    assert set(result["loop_delay_s"]) >= {"count", "min", "median", "p99", "max", "histogram"}
    build_log(log, garbage=False, late={77: 0.021})
    code, out, _ = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--controller", str(HINF)], capsys)
    assert code == 3 and "verdict: FAIL" in out and "exceeds tau_max 20 ms" in out


def test_cli_review_reports_bad_lines_and_still_counts_good_ones(tmp_path, capsys):
    log = tmp_path / "t.log"
    build_log(log)
    code, out, err = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--plot", str(tmp_path / "r.png"),
                              "--bitrate", "500000"], capsys)
    assert code == 0  # the log was read: its bad lines are reported, not a failure
    assert f"{log}:11: bad line (expected '(timestamp) channel frame')" in err
    assert f"{log}:21: bad line (data has an odd number of hex digits)" in err
    assert "VDM_Sensors" in out and " 200 " in out.split("VDM_Sensors")[1].split("\n")[0]
    assert (tmp_path / "r.png").stat().st_size > 1000
    code, out, err = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--json", "--strict"], capsys)
    assert code == 1 and json.loads(out)["input"]["bad_lines"] == 3 and f"{log}:31: bad line (control character" in err


@pytest.mark.parametrize("content", [b"", bytes(range(256)) * 8])
def test_cli_review_empty_and_binary(tmp_path, capsys, content):
    log = tmp_path / "bad.log"
    log.write_bytes(content)
    code, _, err = run_cli(["trace", "review", str(log), "--dbc", str(DBC)], capsys)
    assert code == 1 and ("empty log" in err or "no frames in" in err) and "Traceback" not in err


def test_cli_review_with_a_dbc_that_does_not_match(tmp_path, capsys):
    log = tmp_path / "t.log"
    build_log(log, n=20, garbage=False)
    other = tmp_path / "other.dbc"
    other.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 1024 Other: 2 A\n'
                     ' SG_ X : 0|16@1+ (1,0) [0|65535] "" A\n')
    code, out, err = run_cli(["trace", "review", str(log), "--dbc", str(other)], capsys)
    assert code == 1 and "is a message of" in err and "wrong DBC?" in err
    assert "no loop review" in out and "lacks message 'VDM_Sensors'" in out


def test_review_of_a_canhil_run_agrees_with_the_run_itself(tmp_path, capsys):
    log, summary = tmp_path / "sim.log", tmp_path / "sim.json"
    code, _, _ = run_cli(["sim", "--duration", "1.5", "--trace", str(log), "--summary", str(summary)], capsys)
    assert code == 0
    run = json.loads(summary.read_text())
    code, out, err = run_cli(["trace", "review", str(log), "--controller", str(HINF), "--summary", str(summary),
                              "--window", "0.1", "--json"], capsys)
    r = json.loads(out)
    assert code == 0 and err == "" and r["verdict"]["passed"]
    assert r["input"]["bad_lines"] == 0 and not r["input"]["truncated"] and r["unknown_frames"] == 0
    assert all(m["e2e"] == {} for m in r["messages"])
    assert r["bus_load"]["bitrate"] == run["bus"]["bitrate"]
    assert r["loop_delay_s"]["min"] == pytest.approx(run["loop_delay_s"]["min_s"], abs=2e-6)
    assert r["loop_delay_s"]["max"] == pytest.approx(run["loop_delay_s"]["max_s"], abs=2e-6)
    full = [w["load"] for w in r["bus_load"]["windows"] if w["covered_s"] > 0.0999]  # the run counts whole windows
    assert max(full) == pytest.approx(run["bus_load"]["peak"], abs=0.01)
    assert r["bus_load"]["mean"] == pytest.approx(run["bus_load"]["mean"], abs=0.01)


def test_summary_without_bitrate_is_refused(tmp_path, capsys):
    log = tmp_path / "t.log"
    build_log(log, n=10, garbage=False)
    bad = tmp_path / "s.json"
    bad.write_text('{"bus": {}}')
    code, _, err = run_cli(["trace", "review", str(log), "--summary", str(bad)], capsys)
    assert code == 1 and "no positive integer 'bus.bitrate'" in err
    bad.write_text("{oops")
    code, _, err = run_cli(["trace", "review", str(log), "--summary", str(bad)], capsys)
    assert code == 1 and f"{bad}:1: not valid JSON" in err


def test_bus_load_is_bounded_by_frames_not_by_time(tmp_path, capsys):
    """Two frames a billion seconds apart, two with one timestamp: sparse windows, never above 100 %."""
    log = tmp_path / "far.log"
    log.write_text("(1.000000) can0 0B0#0000000000000000\n(1000000001.000000) can0 0B0#0000000000000000\n"
                   "(1000000001.000000) can0 0B0#0000000000000000\n(99999999999.000000) can0 0B0#00\n")
    code, out, err = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--json", "--bitrate", "500000",
                              "--window", "1e-6"], capsys)
    load = json.loads(out)["bus_load"]
    assert code == 0 and load["busy_windows"] < 1000 and 0 < load["peak"] <= 1 and load["mean"] < 1e-6
    with pytest.raises(SystemExit) as info:
        main(["trace", "review", str(log), "--bitrate", "500000", "--window", "1e-300"])
    assert info.value.code == 2 and "--window: must be from 1e-06" in capsys.readouterr().err


def test_lines_that_used_to_crash_the_readers_are_bad_lines(tmp_path, capsys):
    log = tmp_path / "crash.log"
    good = "(1.000000) can0 0B0#0000000000000000\n"
    log.write_text(good + "(1.000000) can0 #0011\n" + "(" + "9" * 309 + ".0) can0 0B0#00\n"
                   + "(100000000000000000000.000000) can0 0B0#00\n" + "(1e20) can0 0B0#00\n" + good)
    for argv in (["decode"], ["decode", "--json-lines"], ["review", "--bitrate", "500000", "--json"]):
        code, out, err = run_cli(["trace", argv[0], str(log), "--dbc", str(DBC), *argv[1:]], capsys)
        assert code == 0 and "Traceback" not in err and f"{log}:5: bad line" in err
        assert f"{log}:2: bad line (the identifier before '#' is empty)" in err
    assert json.loads(out)["input"]["bad_lines"] == 4 and json.loads(out)["frames"] == 2


def test_bus_load_counts_can_fd_frames_in_both_phases(tmp_path, capsys):
    # The three frames written out bit by bit in test_bus_canfd: (arbitration-phase, data-phase) bits
    # A 000##100 (32, 41), B 555##160 (30, 40), C 15555555##1 55×20 (49, 197).
    log = tmp_path / "fd.log"
    # and a classical frame of a message of the DBC (a log with none would not be read as this bus's)
    log.write_text("(10.000000) can0 000##100\n(10.001000) can0 555##160\n"
                   f"(10.002000) can0 15555555##1{'55' * 20}\n(10.003000) can0 3C0#0F590000\n")
    classical = exact_bits(Frame(0x3C0, bytes.fromhex("0F590000"))) / 500_000
    for data_bitrate, busy_s in ((2_000_000, (32 + 30 + 49) / 500_000 + (41 + 40 + 197) / 2_000_000),
                                 (5_000_000, (32 + 30 + 49) / 500_000 + (41 + 40 + 197) / 5_000_000)):
        code, out, _ = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--json", "--bitrate", "500000",
                                "--data-bitrate", str(data_bitrate)], capsys)
        load = json.loads(out)["bus_load"]
        assert code == 0 and load["fd_frames"] == 3 and load["data_bitrate"] == data_bitrate
        first_start = 10.0 - (32 / 500_000 + 41 / data_bitrate)
        busy_s += classical
        assert sum(w["bits"] for w in load["windows"]) == pytest.approx(busy_s * 500_000, rel=1e-12)
        assert load["mean"] == pytest.approx(busy_s / (10.003 - first_start), rel=1e-9)
    code, out, _ = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--bitrate", "500000"], capsys)
    assert code == 0 and "3 CAN FD frames, data phase at 2000000 bit/s" in out  # the default data bit rate
    code, _, err = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--bitrate", "500000",
                            "--data-bitrate", "250000"], capsys)
    assert code == 1 and "--data-bitrate 250000 is below" in err
    code, out, _ = run_cli(["trace", "review", str(log), "--dbc", str(DBC), "--json", "--bitrate", "4000000"], capsys)
    assert code == 0 and json.loads(out)["bus_load"]["data_bitrate"] == 4_000_000


def test_bus_load_windows_are_those_of_a_load_meter_and_cost_entries_per_frame_not_per_window():
    """Windows of 1 µs (a frame covers about a hundred): the same busy ticks per window and the same peak as
    the bus statistics' LoadMeter counts, with table entries bounded by the frames."""
    import random
    from fractions import Fraction

    from canhil.bus.stats import LoadMeter
    from canhil.bus.units import BitTiming
    from canhil.trace.review import BusLoad

    rnd = random.Random(2)
    load = BusLoad(500_000, 1e-6)
    meter = LoadMeter(BitTiming(500_000), Fraction(1, 1_000_000) * load.tick_bits)  # the same ticks
    t, frames = 1.0, 3000
    for _ in range(frames):
        bits = rnd.randint(47, 160)
        t += bits / 500_000 + rnd.choice([3e-6, 5e-5, 1e-3, 10.0])  # apart: no frame is moved
        load.add_bits(t, bits)
        end = round(t * load.ticks_per_s)
        meter.add(end - bits * load.tick_bits, end)
    assert list(load.busy_windows()) == meter.busy_windows()
    assert load.busy_window_count() == len(meter.busy_windows()) > 50 * frames
    assert load.peak_window() == meter.peak_window(load.end, load.begin)
    assert load.mean() == meter.mean(load.end, load.begin)
    assert len(load._windows) + len(load._runs) <= 3 * frames


def test_a_log_without_a_whole_window_has_no_peak_and_its_mean_over_its_span(tmp_path, capsys):
    """A log shorter than one load window: no window's load can be measured, so there is no peak, and the
    mean is over the log's own span, which the text names; a single frame has no span at all (its mean would
    be 100 % by construction)."""
    one, two = tmp_path / "one.log", tmp_path / "two.log"
    one.write_text("(0.000656) can0 050#32E5DFAE\n")
    two.write_text("(0.000656) can0 050#32E5DFAE\n(0.001560) can0 0B0#C34C2D6B53C49642\n")
    code, out, _ = run_cli(["trace", "review", str(one), "--bitrate", "500000", "--json"], capsys)
    load = json.loads(out)["bus_load"]
    assert code == 0 and load["mean"] is None and load["peak"] is None
    code, out, _ = run_cli(["trace", "review", str(one), "--bitrate", "500000"], capsys)
    assert "one frame, no span to measure a load over" in out and "100.00 %" not in out
    code, out, _ = run_cli(["trace", "review", str(two), "--bitrate", "500000", "--json"], capsys)
    load = json.loads(out)["bus_load"]
    bits = [exact_bits(Frame(0x050, bytes.fromhex("32E5DFAE"))),
            exact_bits(Frame(0x0B0, bytes.fromhex("C34C2D6B53C49642")))]
    span = 0.001560 - (0.000656 - bits[0] / BITRATE)
    assert load["peak"] is None and load["span_s"] == pytest.approx(span)
    assert load["mean"] == pytest.approx(sum(bits) / BITRATE / span)
    code, out, _ = run_cli(["trace", "review", str(two), "--bitrate", "500000"], capsys)
    line = next(line for line in out.splitlines() if line.startswith("bus load"))
    assert f"mean {100 * load['mean']:.2f} % over the log's {span * 1000:.3f} ms" in line
    assert "no peak" in line and "(window at" not in line


def test_the_vehicles_fallbacks_are_replayed_from_the_commands(tmp_path):
    """The vehicle falls back at a command it does not apply, and after 50 ms without one."""
    truth = build_log(tmp_path / "f.log", garbage=False, fallback=range(150, 160))
    r = review(tmp_path / "f.log")
    f = r["fallback"]
    assert f["events"] == 1 and f["loop_closed_at_s"] == pytest.approx(truth.delays[0], abs=1e-6)
    resumed = 1.60 + 0.002 + (160 % 7) * 0.0005
    steered = (truth.fallback_times[0] - truth.delays[0]) + (r["end_s"] - resumed)
    assert f["steered_fraction"] == pytest.approx(steered / r["duration_s"], rel=1e-9)
    assert f["episodes"] == [{"start": pytest.approx(truth.fallback_times[0], abs=1e-6),
                              "end": pytest.approx(1.60 + 0.002 + (160 % 7) * 0.0005, abs=1e-6)}]
    build_log(tmp_path / "d.log", garbage=False, drop=range(50, 60), late={49: 0.0})  # 110 ms without a command
    f = review(tmp_path / "d.log")["fallback"]
    last = 0.49 + 0.002 + (49 % 7) * 0.0005
    assert f["events"] == 1 and f["episodes"][0]["start"] == pytest.approx(last + 0.05, abs=1e-6)
    build_log(tmp_path / "ok.log", garbage=False, drop=range(50, 53))  # 40 ms: within the timeout
    assert review(tmp_path / "ok.log")["fallback"]["events"] == 0


def test_the_verdict_is_a_table_of_named_checks_that_skips_what_it_cannot_judge(tmp_path, capsys):
    build_log(tmp_path / "t.log", garbage=False)  # the driver's request never stays at 0: no window to judge
    r = review(tmp_path / "t.log", limits=Limits(tau_max_s=0.02, u_max=U_MAX))
    checks = {c["name"]: c for c in r["verdict"]["checks"]}
    assert list(checks) == ["loop_closed", "loop_delay_bound", "limits_respected", "no_oscillation",
                            "no_saturation_after_steering", "no_fallback"]
    assert checks["loop_delay_bound"] == {"name": "loop_delay_bound", "value": pytest.approx(0.005), "limit": 0.02,
                                          "unit": "s", "passed": True, "message": "", "relation": "<=",
                                          "status": "passed"}
    oscillation = checks["no_oscillation"]
    assert oscillation["status"] == "skipped" and "does not return to 0" in oscillation["message"]
    assert r["verdict"]["passed"]  # skipped is not failed; the table says what was not judged
    code, out, _ = run_cli(["trace", "review", str(tmp_path / "t.log"), "--controller", str(HINF)], capsys)
    assert code == 0 and "verdict: PASS (2 of 6 checks skipped: the log cannot tell)" in out and "no_oscillation" in out


def test_sampling_instants_that_are_not_regular_are_not_measured_and_cost_no_memory(tmp_path):
    """Samples 1 ms apart, then none for a day: a grid of the median spacing over the log's span would hold 86
    million points. The measure refuses samples that do not fill their grid, and says why."""
    contract = Contract.load(DBC)
    lines = []
    for k in range(400):
        t = k * 0.001 + (86_400.0 if k >= 200 else 0.0)
        st = sample_time_ms(round(t * 1e9))
        sensors = contract.sensors.encode({"YawRate": 0.0, "LatAccel": 0.0, "VehSpeed": 30.0, "SteerWheelReq": 0.0,
                                           "SampleTime": st}, counter=k % 15)
        chassis = contract.chassis.encode({"FyfActual": 10.0, "LatVelocity": 0.0, "SteerAngleActual": 0.0},
                                          counter=k % 15)
        lines += [f"({t + 0.0002:.6f}) can0 1A0#{sensors.hex().upper()}\n",
                  f"({t + 0.0004:.6f}) can0 1A2#{chassis.hex().upper()}\n"]
    (tmp_path / "r.log").write_text("".join(lines))
    osc = review(tmp_path / "r.log")["oscillation"]
    assert osc["samples"] == 400 and osc["fyf_hf_rms_n"] is None and "not regular" in osc["problem"]
