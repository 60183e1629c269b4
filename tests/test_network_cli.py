"""``--network`` on every command that runs or analyses the loop: sim, vehicle and controller in real time, run,
paper, bus analyze and simulate, codesign, sweep and trace review; a bad map is a one-line error before anything
runs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from canhil.bus.presets import get_preset
from canhil.cli import codesign as codesign_cli
from canhil.cli import main
from canhil.cli import run as run_cli
from canhil.codesign.network import loop_delay
from canhil.codesign.runs import run as codesign_run
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec
from canhil.pytest_plugin import CanhilHil
from canhil.study import space
from canhil.study.tasks import run_task
from canhil.vehicle.manoeuvres import get_manoeuvre
from foreign_networks import foreign, opendbc
from realtime_threads import run_threads

HINF = default_controller_path("hinf")


@pytest.fixture(scope="module")
def networks(tmp_path_factory):
    folder = tmp_path_factory.mktemp("networks")
    return foreign(folder), opendbc(folder)


def cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_sim_runs_on_a_map_and_says_how_it_measured_the_loop_delay(networks, capsys):
    code, out, _ = cli(["sim", "--network", str(networks[0]), "--bus", "ideal", "--duration", "2"], capsys)
    assert code == 0
    assert "over 200 commands (from the newest sample delivered before the command: the command has no echo)" in out
    assert "saturation unknown (no status on this network)" in out
    code, out, _ = cli(["sim", "--network", str(networks[0]), "--bus", "ideal", "--duration", "2", "--json"], capsys)
    s = json.loads(out)
    assert code == 0 and s["loop_delay_measure"] == "newest-delivered-sample" and s["commands_applied"] == 200


@pytest.mark.parametrize("argv", [
    ["sim"], ["bus", "analyze", "--bitrate", "125000"], ["bus", "simulate", "--bitrate", "125000", "--duration", "1"],
    ["paper", "--quick"], ["codesign", "--bitrate", "125000"], ["sweep", "--param", "law=hinf"],
])
def test_a_bad_map_is_a_one_line_error_before_anything_runs(argv, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('dbc = "x.dbc"\n[sensors]\nmessage = "S"\nyaw_rat = "Y"\n')
    out = ["--out", str(tmp_path / "out")] if argv[0] in ("paper", "codesign", "sweep") else []
    code, stdout, err = cli([*argv, *out, "--network", str(bad)], capsys)
    assert code == 1 and stdout == ""
    assert err.strip().splitlines() == [f"canhil {argv[0]}: error: {bad}:4: sensors.yaw_rat: unknown key (known: "
                                        "message, e2e, data_id, crc, counter, period_ms, yaw_rate, speed, "
                                        "steer_request, lat_accel, sample_time)"]
    assert not (tmp_path / "out").exists()


def test_bus_analyze_of_a_map_gives_the_control_frames_among_the_restbus_and_the_loops_bound(networks, capsys):
    prius = networks[1]
    code, out, _ = cli(["bus", "analyze", "--network", str(prius), "--bitrate", "250000", "--json"], capsys)
    report = json.loads(out)
    assert code == 0 and report["network"] == str(prius)
    cycles = {m["name"]: m["cycle_ms"] for m in report["messages"]}
    assert len(cycles) == 29 and cycles["YawSensorCluster"] == cycles["SteerCommand"] == 10
    assert {v for k, v in cycles.items() if k not in ("YawSensorCluster", "SteerCommand", "ChassisState")} == {20}
    wcrt = {m["name"]: m["wcrt_s"] for m in report["messages"]}
    budget = report["loop_delay_budget"]
    assert budget["sensor_wcrt_s"] == wcrt["YawSensorCluster"] and budget["command_wcrt_s"] == wcrt["SteerCommand"]
    assert budget["total_s"] == pytest.approx(wcrt["YawSensorCluster"] + 0.010 + wcrt["SteerCommand"] + 2 / 250_000)
    code, out, _ = cli(["bus", "analyze", "--network", str(prius), "--bitrate", "250000"], capsys)
    assert "loop (YawSensorCluster, ChassisState, SteerCommand): worst-case loop delay" in out
    # the same DBC without the map: no cycle time at all
    code, _, err = cli(["bus", "analyze", str(prius.with_suffix(".dbc")), "--bitrate", "250000"], capsys)
    assert code == 1 and "none with a cycle time" in err


def test_bus_simulate_plays_the_maps_periods(networks, capsys):
    code, out, _ = cli(["bus", "simulate", "--network", str(networks[1]), "--bitrate", "500000", "--duration", "1",
                        "--json"], capsys)
    frames = {m["name"]: m["count"] for m in json.loads(out)["messages"]}
    assert code == 0 and frames["KINEMATICS"] == 50 and frames["SteerCommand"] == 100


def test_trace_review_of_a_run_on_a_map_reviews_its_roles(networks, tmp_path, capsys):
    roles = networks[0]
    trace, summary = tmp_path / "t.log", tmp_path / "s.json"
    assert main(["sim", "--network", str(roles), "--bus", "ideal", "--trace", str(trace), "--summary", str(summary),
                 "--duration", "2"]) == 0
    capsys.readouterr()
    run = json.loads(summary.read_text())
    code, out, _ = cli(["trace", "review", str(trace), "--network", str(roles), "--summary", str(summary),
                        "--controller", str(HINF), "--json"], capsys)
    review = json.loads(out)
    assert code == 0 and review["network"] == str(roles) and review["verdict"]["passed"]
    assert review["loop_delay_s"]["count"] == run["loop_delay_s"]["count"] == 200
    assert review["loop_delay_s"]["max"] == pytest.approx(run["loop_delay_s"]["max_s"], abs=1e-6)
    assert review["ctrl_status"]["note"].startswith("the network's command has no status")
    assert {m["name"] for m in review["messages"]} >= {"YawSensorCluster", "SteerCommand", "ChassisState"}
    assert any("echoes no sample" in n for n in review["notes"])
    code, out, _ = cli(["trace", "review", str(trace), "--network", str(roles), "--summary", str(summary)], capsys)
    assert "CtrlStatus: the network's command has no status: every valid command is applied" in out
    # its DBC without the map: the packaged map's roles are not there
    code, out, _ = cli(["trace", "review", str(trace), "--dbc", str(roles.with_suffix(".dbc")), "--summary",
                        str(summary)], capsys)
    assert "no loop review: " in out and "lacks message 'VDM_Sensors'" in out


def test_run_checks_the_map_first_and_hands_it_to_both_processes(networks, tmp_path, capsys):
    roles = networks[0]
    parser = argparse.ArgumentParser()
    run_cli.add_arguments(parser)
    args = parser.parse_args(["--interface", "socketcan", "--channel", "vcan0", "--network", str(roles)])
    vehicle, controller = run_cli._passthrough(args)
    for argv in (vehicle, controller):
        assert argv[argv.index("--network") + 1] == str(roles)
    roles.with_name("narrow.toml").write_text(roles.read_text().replace('"SteerCommand"\n',
                                                                        '"SteerCommand"\nperiod_ms = 1\n'))
    code, _, err = cli(["run", "--interface", "socketcan", "--channel", "vcan0", "--network",
                        str(roles.with_name("narrow.toml"))], capsys)
    assert code == 1 and "command.period_ms: message 'SteerCommand'" in err  # before any process started


@pytest.mark.slow
def test_the_vehicle_and_the_controller_in_real_time_on_a_map(networks):
    """Both ECUs on the wall clock (two threads, python-can's virtual interface), as canhil vehicle and canhil
    controller run them; skipped with the lateness seen if the host stalled them beyond the bound."""
    vehicle, ctl = run_threads(VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("ideal"), duration_s=1.5),
                               ControllerSpec(controller=load_controller(HINF)), time_scale=2.0, max_lateness_s=0.015,
                               channel="canhil-network-test", network=networks[0])
    assert vehicle["commands_applied"] > 120 and vehicle["loop_delay_measure"] == "newest-delivered-sample"
    assert vehicle["frames"]["YawSensorCluster"] == pytest.approx(150, abs=2)
    assert ctl["commands"].get("ACTIVE", 0) > 120 and ctl["commands_withheld"] <= 2


def test_on_the_wire_the_mapped_loop_delay_runs_from_the_newest_sample_sent_to_the_commands_receipt(networks):
    """A real bus and a network without echo: the vehicle has no emulated delivery to count from, so a command's
    delay runs from the newest sample it sent before the command was received, to that receipt."""
    vehicle, ctl = run_threads(VehicleSpec(scenario=get_manoeuvre("slc"), preset=None, duration_s=1.5),
                               ControllerSpec(controller=load_controller(HINF)), time_scale=2.0, max_lateness_s=0.015,
                               channel="canhil-network-wire-test", network=networks[0])
    assert vehicle["bus_timing"] == "wire" and vehicle["loop_delay_measure"] == "newest-delivered-sample"
    assert vehicle["commands_applied"] > 120 and vehicle["loop_delay_s"]["count"] > 120
    # on python-can's virtual bus a command comes within the period after the sample it answers
    assert 0.0005 < vehicle["loop_delay_s"]["median_s"] < 0.010  # the controller sends 1 ms after the sample
    assert ctl["commands"].get("ACTIVE", 0) > 120


def test_codesign_designs_for_and_runs_on_a_map(networks):
    args = argparse.Namespace(network=networks[1], dbc=None, bus=None, bitrate=250_000, presets=None,
                              sensor_period=None, controller_period=None, event_triggered=False, sensor_id=None,
                              command_id=None, out=Path("unused"))
    net = codesign_cli.network(args)
    assert net.contract.command.name == "SteerCommand" and net.dbc_path == networks[1].with_suffix(".dbc")
    delay = loop_delay(net)
    assert delay.bounded and delay.budget.messages == 29
    outcome = codesign_run(net, load_controller(HINF), get_manoeuvre("slc"), duration_s=2.0)
    assert outcome.metrics["loop_delay_count"] >= 195
    assert outcome.metrics["loop_delay_max_s"] <= delay.bound_s
    assert outcome.metrics["saturated_fraction"] is None  # no status on this network


def test_a_sweeps_point_runs_on_a_map(networks):
    (inputs,) = space.grid([space.parse_range("law=hinf")], {"bitrate": 250_000, "phasing": "synchronous",
                                                              "seed": 1, "load_scale": 1.0})
    roles = networks[1]
    row = run_task(inputs, None, get_preset("loaded").to_dict(), str(roles.with_suffix(".dbc")), 1.5, str(roles))
    assert row["error"] == "" and row["loop_delay_count"] >= 145 and row["worst_loop_delay_s"] > 0.015


@pytest.mark.slow
def test_paper_style_runs_on_a_map(networks, tmp_path, capsys):
    code, out, _ = cli(["paper", "--network", str(networks[0]), "--scenario", "slc", "--law", "hinf", "--bus",
                        "ideal", "--reading", "axle", "--jobs", "1", "--out", str(tmp_path), "--json"], capsys)
    assert code == 0
    doc = json.loads((tmp_path / "metrics.json").read_text())
    (run,) = doc["runs"]
    assert run["metrics"]["loop_delay_trace"]["agrees"] is None  # no echo: nothing to compare the trace with
    assert run["metrics"]["loop_delay_s"]["count"] >= 590
    assert "cannot be checked against the vehicle ECU's own statistics" in (tmp_path / "results.md").read_text()


def test_sim_runs_a_users_controller_file_on_a_map(networks, tmp_path, capsys):
    (tmp_path / "mine.py").write_text(
        "from canhil import hil\n\n\nclass P:\n    period_s = 0.01\n\n    def step(self, t_s, inputs):\n"
        "        error = inputs['YawRateDeg'] / 57.29577951308232 - hil.yaw_rate_reference(\n"
        "            inputs['steer_request'], inputs['VehicleSpeedKmh'] / 3.6)\n"
        "        return {'FyfDemand': -30000.0 * error}\n")
    code, out, _ = cli(["sim", "--controller-py", f"{tmp_path / 'mine.py'}:P", "--network", str(networks[0]),
                        "--bus", "ideal", "--duration", "2", "--json"], capsys)
    s = json.loads(out)
    assert code == 0 and s["commands_applied"] == 200 and s["controller"]["dut"]["faults"] == {}


def test_the_pytest_fixture_runs_on_the_network_of_its_option(networks, tmp_path):
    class Quiet:
        period_s = 0.01

        def step(self, t_s, inputs):
            return {"front_force": 0.0}

    result = CanhilHil("ideal", tmp_path, network=str(networks[0])).run(Quiet(), duration_s=0.5)
    assert result.metrics["frames"]["YawSensorCluster"] == 50 and result.trace.is_file()


def test_the_review_of_a_mapped_loop_catches_its_limit_cycle_on_the_maps_own_signals(networks, tmp_path, capsys):
    """The paper-tuned LQR rings on the loaded bus: on the foreign network (no echo, no sample time, no status,
    the front force in kN) the review measures the oscillation on the DBC's own signals and fails the verdict
    as it does on the packaged network; the loop delays it reads are the ones the vehicle measured."""
    log = tmp_path / "lqr.log"
    code, out, _ = cli(["sim", "--network", str(networks[0]), "--bus", "loaded", "--law", "lqr-paper", "--trace",
                        str(log), "--json"], capsys)
    run = json.loads(out)
    assert code == 0 and run["loop_delay_measure"] == "newest-delivered-sample"
    code, out, _ = cli(["trace", "review", str(log), "--network", str(networks[0]), "--bitrate", "125000",
                        "--controller", str(default_controller_path("lqr-paper")), "--json"], capsys)
    r = json.loads(out)
    assert code == 3 and not r["verdict"]["passed"]
    osc = r["oscillation"]
    assert osc["fyf"] == "ChassisState.FrontForceKn" and osc["steer"] == "YawSensorCluster.SteerRequestDeg"
    checks = {c["name"]: c for c in r["verdict"]["checks"]}
    oscillation = checks["no_oscillation"]
    assert oscillation["status"] == "failed" and osc["fyf_hf_rms_n"] > 5 * oscillation["limit"]
    assert checks["no_saturation_after_steering"]["status"] == "failed"
    assert checks["loop_closed"]["status"] == checks["no_fallback"]["status"] == "passed"
    assert r["loop_delay_s"]["count"] == run["loop_delay_s"]["count"]
    assert r["loop_delay_s"]["max"] == pytest.approx(run["loop_delay_s"]["max_s"], abs=2e-6)
