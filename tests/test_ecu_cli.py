"""The ECU commands from the outside: a run's JSON contract, and bad input as one-line errors with non-zero exit."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from canhil.cli import main

SUMMARY_FIELDS = ("rms_yaw_error_deg_s", "max_abs_fyf_n", "saturated_fraction", "loop_delay_s", "frames",
                  "e2e_errors", "fallback_events")


def test_sim_json_summary_has_the_contract_fields(capsys, tmp_path):
    assert main(["sim", "--bus", "ideal", "--duration", "1", "--json", "--trace", str(tmp_path / "t.log")]) == 0
    s = json.loads(capsys.readouterr().out)
    for name in SUMMARY_FIELDS:
        assert name in s
    assert set(s["loop_delay_s"]) >= {"min_s", "median_s", "p99_s", "max_s", "count"}
    assert s["frames"]["VDM_Sensors"] == 100 and s["frames"]["LCC_Command"] >= 98
    assert (tmp_path / "t.log").read_text().count("\n") == sum(s["frames"].values())


def test_a_sim_process_exits_at_once_with_its_trace_summary_and_warning_complete(tmp_path):
    """``canhil sim`` skips the interpreter's teardown: what it wrote must all be there first."""
    trace, summary = tmp_path / "t.log", tmp_path / "s.json"
    argv = ["sim", "--bus", "loaded", "--law", "lqr-paper", "--duration", "1", "--json", "--trace", str(trace),
            "--summary", str(summary)]
    p = subprocess.run([sys.executable, "-m", "canhil", *argv], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert json.loads(summary.read_text()) == s
    assert trace.read_text().count("\n") == sum(s["frames"].values()) > 500  # the restbus is in the trace too
    assert "warning" in p.stderr  # its margin does not cover the loaded bus: said after the summary


def test_sim_plain_output_is_readable(capsys):
    assert main(["sim", "--bus", "ideal", "--duration", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "loop delay" in out and "yaw-rate error" in out


@pytest.mark.parametrize("argv, needle", [
    (["sim", "--bus", "nosuch"], "unknown bus preset 'nosuch'"),
    (["sim", "--scenario", "nosuch"], "unknown scenario 'nosuch'"),
    (["sim", "--law", "nosuch"], "nosuch"),
    (["sim", "--controller", "missing.json"], "missing.json"),
    (["sim", "--vehicle-fault", "VDM_Sensors:melt:1-2"], "unknown kind 'melt'"),
    (["sim", "--vehicle-fault", "LCC_Command:crc:1-2"], "this ECU sends only"),
    (["run", "--interface", "virtual", "--channel", "x"], "virtual interface works within one process"),
    (["vehicle", "--interface", "nosuch", "--channel", "x"], "unknown interface 'nosuch'"),
    (["vehicle", "--interface", "udp_multicast", "--channel", "x"], "not allowed"),
])
def test_bad_input_is_one_line_and_non_zero(capsys, argv, needle):
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_invalid_controller_file_names_the_file(capsys, tmp_path):
    bad = tmp_path / "ctl.json"
    bad.write_text('{"law": "hinf"}')
    assert main(["sim", "--controller", str(bad)]) != 0
    err = capsys.readouterr().err
    assert str(bad) in err and err.count("\n") == 1


def test_bad_presets_file_names_the_file(capsys, tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text("[mine]\nbitrate = 0\n")
    assert main(["sim", "--presets", str(bad), "--bus", "mine"]) != 0
    err = capsys.readouterr().err
    assert "bitrate" in err and err.count("\n") == 1


def test_user_preset_is_used(capsys, tmp_path):
    mine = tmp_path / "p.toml"
    mine.write_text('[mine]\nbitrate = 250000\nrestbus = true\nphasing = "random"\nseed = 3\n')
    assert main(["sim", "--presets", str(mine), "--bus", "mine", "--duration", "0.5", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["bus"]["bitrate"] == 250000 and "ESC_WheelSpeeds" in s["frames"]


def test_socketcan_without_the_channel_is_a_clear_error():
    """On a kernel without SocketCAN, or without vcan9: a one-line transport error, exit 1, no traceback."""
    p = subprocess.run([sys.executable, "-m", "canhil", "vehicle", "--interface", "socketcan", "--channel",
                        "vcan9", "--duration", "0.1"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert "cannot open socketcan channel 'vcan9'" in p.stderr and "Traceback" not in p.stderr


def test_sim_prints_the_analytical_worst_case_and_warns_when_it_exceeds_tau_max(capsys):
    # lqr-paper's real-loop margin (10 ms) cannot cover loaded's worst case (25.7 ms) + half a period
    assert main(["sim", "--bus", "loaded", "--duration", "1", "--law", "lqr-paper", "--json"]) == 0
    captured = capsys.readouterr()
    s = json.loads(captured.out)
    budget = s["loop_delay_budget"]
    assert s["loop_delay_s"]["max_s"] <= budget["total_s"]
    assert budget["total_s"] > s["tau_max_s"]  # 125 kbit/s with the restbus can exceed the design's 20 ms
    assert "can cause up to" in captured.err and "real-loop margin" in captured.err
    assert main(["sim", "--bus", "loaded", "--duration", "1", "--law", "hinf"]) == 0  # covered: no warning
    assert capsys.readouterr().err == ""
    assert main(["sim", "--bus", "ideal", "--duration", "0.5"]) == 0
    captured = capsys.readouterr()
    assert "analytical worst case" in captured.out and captured.err == ""


def test_the_vehicle_reports_and_checks_the_limit_of_the_controller_it_runs_with(capsys, tmp_path):
    from canhil.control.law import default_controller_path

    doc = json.loads(default_controller_path("lqr-paper").read_text())
    doc["u_max"] = 2250.0  # the per-wheel reading of u1max: the vehicle must not report the axle's 1125 N
    wheel = tmp_path / "lqr-paper-wheel.json"
    wheel.write_text(json.dumps(doc))
    assert main(["sim", "--bus", "ideal", "--scenario", "dlc", "--duration", "3", "--controller", str(wheel)]) == 0
    out = capsys.readouterr().out
    assert "limit 2250 N" in out
    assert main(["sim", "--bus", "ideal", "--duration", "1", "--json", "--controller", str(wheel)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["u_max_n"] == 2250.0 and s["commands_over_limit"] == 0
    assert s["max_abs_fyf_demand_n"] <= s["u_max_n"] + 0.05
