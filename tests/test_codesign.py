"""canhil codesign: the design covers the bus's worst case, the runs stay within it, infeasible buses get
network changes that are re-analysed and designed for."""

import json

import pytest

from canhil.bus.presets import get_preset
from canhil.cli import main
from canhil.codec.dbc import default_dbc_path
from canhil.codesign.flow import codesign
from canhil.codesign.network import Network, loop_delay


@pytest.fixture(scope="module")
def answers(tmp_path_factory):
    out = {}
    for bus in ("loaded", "ideal"):
        folder = tmp_path_factory.mktemp(bus)
        assert main(["codesign", "--bus", bus, "--scenario", "slc", "--out", str(folder)]) == 0
        out[bus] = json.loads((folder / "codesign.json").read_text())
        out[bus]["folder"] = folder
    return out


@pytest.mark.slow
def test_loaded_design_covers_the_worst_case_and_runs_stay_within_it(answers):
    doc = answers["loaded"]
    worst = doc["loop_delay"]["bound_s"]
    assert worst == pytest.approx(0.025656, abs=1e-6)  # the revised RTA of the loaded bus
    assert doc["verdict"] == "certified"
    assert doc["tau_s"] >= doc["loop_delay"]["with_hold_s"] > worst
    assert doc["controller"]["tau_max"] == doc["tau_s"]
    assert doc["check"]["ok"] and doc["check"]["margin_s"] >= doc["check"]["required_s"]
    for run in doc["runs"]:
        assert 0 < run["loop_delay_max_s"] <= worst
        assert run["loop_delay_count"] > 500
    folder = doc["folder"]
    assert (folder / "controller.json").is_file() and (folder / "figures" / "slc.png").is_file()
    text = (folder / "codesign.md").read_text()
    assert "Verdict: certified" in text and "25.66 ms" in text


@pytest.mark.slow
def test_ideal_bus_gives_a_smaller_tau_and_a_faster_controller(answers):
    ideal, loaded = answers["ideal"], answers["loaded"]
    assert ideal["tau_s"] < loaded["tau_s"]
    assert ideal["check"]["crossover_hz"] > loaded["check"]["crossover_hz"]
    assert abs(ideal["controller"]["K"][1]) > abs(loaded["controller"]["K"][1])


@pytest.fixture(scope="module")
def infeasible():
    net = Network.load(default_dbc_path(), get_preset("loaded"), controller_period_s=0.05)
    return net, codesign(net, law="lqr", manoeuvres=())


def test_infeasible_bus_is_reported_with_the_laws_limit(infeasible):
    net, result = infeasible
    assert result.verdict == "infeasible" and result.controller is None
    margin = 0.0785  # the Bryson LQR's verified delay margin: its largest tau
    assert result.tau_limit_s == pytest.approx(margin, abs=0.003)
    assert result.tau_s > result.tau_limit_s


def test_each_proposal_is_re_analysed_and_makes_it_feasible(infeasible):
    net, result = infeasible
    kinds = {p.kind: p for p in result.proposals}
    assert set(kinds) == {"bitrate", "controller_period", "event_triggered", "priorities"}
    for p in result.proposals:
        assert p.network is not None, p.change
        again = loop_delay(p.network)  # independent re-analysis of the changed network
        assert again.with_hold_s == pytest.approx(p.delay.with_hold_s)
        assert result.safety * again.with_hold_s <= result.tau_limit_s
        assert p.feasible and p.check.margin_s >= again.with_hold_s
    assert kinds["bitrate"].network.preset.bitrate > net.preset.bitrate
    assert kinds["controller_period"].network.controller_period_s < 0.05
    moved = kinds["priorities"].network
    assert moved.contract.sensors.frame_id < net.contract.sensors.frame_id
    assert loop_delay(moved).budget.schedulable  # every message of the DBC still meets its deadline


def test_bad_input_is_one_line(capsys, tmp_path):
    assert main(["codesign", "--dbc", str(default_dbc_path()), "--out", str(tmp_path)]) == 1
    assert "--dbc needs --bitrate" in capsys.readouterr().err
    assert main(["codesign", "--bus", "nosuch", "--out", str(tmp_path)]) == 1
    assert "unknown bus preset" in capsys.readouterr().err
    assert main(["codesign", "--safety", "0.5", "--out", str(tmp_path)]) == 1
    assert "--safety must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["codesign", "--sensor-id", "zz"])
