"""canhil codesign: the design is judged on the loop that runs (as canhil sim judges a file at load), the runs
stay within the worst case, buses that do not certify the law get network changes judged the same way.

Every verdict is checked here against the real loop itself (the closed loop's spectral radius over delays and
rear stiffnesses) and against the check canhil sim makes, not against the numbers codesign reports."""

import copy
import json

import cantools
import numpy as np
import pytest

from canhil.bus.presets import get_preset
from canhil.cli import main
from canhil.cli.sim import _margin_warning
from canhil.codec.dbc import default_dbc_path
from canhil.codesign import design, priority, proposals
from canhil.codesign.flow import codesign
from canhil.codesign.network import Network, loop_delay, loop_period
from canhil.control.model import DesignPlant
from canhil.control.realloop import RealLoop
from canhil.control.reverify import reverify
from canhil.ecu import runner
from canhil.vehicle.afi import design_model
from canhil.vehicle.params import VehicleParams

LAMBDAS = (-1.0, -0.5, 0.0, 0.5, 1.0)


def radii(cf, period_s, delays):
    """The real loop's spectral radius at each loop delay, worst over the rear stiffnesses."""
    loop = RealLoop.from_file(cf.vehicle, cf.inner, cf.K, period_s)
    return np.array([max(loop.spectral_radius(lam, float(tau))[0] for lam in LAMBDAS) for tau in delays])


def stable_up_to(cf, period_s, tau_s):
    return bool(np.all(radii(cf, period_s, np.linspace(0.0, tau_s, 30)) < 1.0))


def sim_warns(cf, net):
    """What canhil sim says at load about this controller file on this network."""
    return _margin_warning(cf, loop_delay(net).budget, {})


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
    assert doc["check"]["ok"] and doc["check"]["real_margin_s"] >= doc["check"]["real_required_s"]
    assert doc["decided_by"] == "real loop"
    for run in doc["runs"]:
        assert 0 < run["loop_delay_max_s"] <= worst
        assert run["loop_delay_count"] > 500
    folder = doc["folder"]
    assert (folder / "controller.json").is_file() and (folder / "figures" / "slc.png").is_file()
    text = (folder / "codesign.md").read_text()
    assert "Verdict: certified" in text and "25.66 ms" in text and "real-loop margin" in text and "AFI" in text


@pytest.mark.slow
def test_ideal_bus_gives_a_smaller_tau_and_a_faster_controller(answers):
    ideal, loaded = answers["ideal"], answers["loaded"]
    assert ideal["tau_s"] < loaded["tau_s"]
    assert ideal["check"]["crossover_hz"] > loaded["check"]["crossover_hz"]
    assert abs(ideal["controller"]["K"][1]) > abs(loaded["controller"]["K"][1])


def test_lqr_on_loaded_is_certified_and_the_real_loop_agrees():
    net = Network.load(default_dbc_path(), get_preset("loaded"))
    result = codesign(net, law="lqr", manoeuvres=())
    assert result.verdict == "certified" and result.decided_by == "real loop"
    worst = loop_delay(net).bound_s
    needed = worst + 0.01 / 2  # worst-case loop delay + half the 10 ms period
    assert result.check.real_required_s == pytest.approx(needed)
    assert stable_up_to(result.controller, 0.01, needed)
    assert sim_warns(result.controller, net) is None


def test_the_real_loop_decides_where_the_afi_model_would_pass():
    # a 50 ms sensor on the fast ideal bus: 50.7 ms of worst-case loop delay; the Bryson LQR's AFI margin
    # (78.5 ms) covers loop delay + hold, but the loop that runs goes unstable before 50.7 + 5 ms
    net = Network.load(default_dbc_path(), get_preset("ideal"), sensor_period_s=0.05)
    result = codesign(net, law="lqr", manoeuvres=())
    assert result.verdict == "infeasible" and result.decided_by == "real loop"
    assert result.check.afi_ok and not result.check.ok
    cf, worst = result.controller, loop_delay(net).bound_s
    assert radii(cf, 0.01, [worst + 0.005]).max() >= 1.0  # unstable at the worst case + half a period
    assert "may oscillate" in sim_warns(cf, net)
    kinds = {p.kind: p for p in result.proposals}
    assert kinds["bitrate"].network is None and kinds["controller_period"].network is None
    assert kinds["priorities"].network is None
    event = kinds["event_triggered"]
    assert event.feasible
    again = loop_delay(event.network)  # independent re-analysis of the changed network
    assert again.bound_s == pytest.approx(event.delay.bound_s)
    period = loop_period(again.budget)
    assert period == 0.05 and stable_up_to(event.judgement.controller, period, again.bound_s + period / 2)


@pytest.fixture(scope="module")
def infeasible():
    net = Network.load(default_dbc_path(), get_preset("loaded"), controller_period_s=0.05)
    return net, codesign(net, law="lqr", manoeuvres=())


def test_a_slow_controller_is_not_certified_for_the_right_reason(infeasible):
    net, result = infeasible
    assert result.verdict == "infeasible" and result.decided_by == "real loop"
    needed = loop_delay(net).bound_s + 0.05 / 2
    assert radii(result.controller, 0.05, [needed]).max() >= 1.0
    assert "may oscillate" in sim_warns(result.controller, net)


def test_each_proposal_is_re_analysed_and_certified_on_the_real_loop(infeasible):
    net, result = infeasible
    kinds = {p.kind: p for p in result.proposals}
    assert set(kinds) == {"bitrate", "controller_period", "event_triggered", "priorities"}
    for p in result.proposals:
        assert p.network is not None and p.feasible, p.change
        again = loop_delay(p.network)  # independent re-analysis of the changed network
        assert again.bound_s == pytest.approx(p.delay.bound_s)
        period = loop_period(again.budget)
        cf = p.judgement.controller
        assert stable_up_to(cf, period, again.bound_s + period / 2), p.change
        assert sim_warns(cf, p.network) is None, p.change
    assert kinds["bitrate"].network.preset.bitrate > net.preset.bitrate
    assert kinds["controller_period"].network.controller_period_s < 0.05
    moved = kinds["priorities"].network
    assert moved.contract.sensors.frame_id < net.contract.sensors.frame_id
    assert loop_delay(moved).budget.schedulable  # every message of the DBC still meets its deadline


def test_the_paper_like_lqr_is_refused_and_no_network_change_is_claimed():
    net = Network.load(default_dbc_path(), get_preset("loaded"))
    result = codesign(net, law="lqr-paper", manoeuvres=())
    assert result.verdict == "infeasible" and not any(p.feasible for p in result.proposals)
    cf = result.controller
    fastest = net.replace(preset=net.preset.with_bitrate(1_000_000))  # the best a bit rate can do
    assert radii(cf, 0.01, [loop_delay(fastest).bound_s + 0.005]).max() >= 1.0
    assert "may oscillate" in sim_warns(cf, fastest)


def test_bad_input_is_one_line(capsys, tmp_path):
    assert main(["codesign", "--dbc", str(default_dbc_path()), "--out", str(tmp_path)]) == 1
    assert "--dbc needs --bitrate" in capsys.readouterr().err
    assert main(["codesign", "--bus", "nosuch", "--out", str(tmp_path)]) == 1
    assert "unknown bus preset" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["codesign", "--safety", "0.5", "--out", str(tmp_path)])
    assert info.value.code == 2 and "--safety: must be from 1 to 10" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["codesign", "--sensor-id", "zz"])


def verdict_of(folder, code):
    """codesign.json, codesign.md and the exit status of one answer, checked to give one verdict."""
    doc = json.loads((folder / "codesign.json").read_text())
    md = (folder / "codesign.md").read_text()
    assert f"**Verdict: {doc['verdict']}.**" in md
    assert code == (0 if doc["verdict"] == "certified" else 3)
    if doc["verdict"] == "certified":
        assert doc["loop_closed"] and doc["bound_held"] and all(r["within_bound"] for r in doc["runs"])
        assert " | NO" not in md.partition("## Virtual-time runs")[2]
    return doc, md


SLOW_SENSOR = ["codesign", "--bus", "ideal", "--sensor-period", "0.04", "--scenario", "slc"]


def test_a_slow_sensor_closes_the_loop_with_a_staleness_limit_that_follows_it(tmp_path):
    # 40 ms sensor frames: a fixed 30 ms staleness limit never sees fresh data; three periods (120 ms) do
    code = main([*SLOW_SENSOR, "--out", str(tmp_path)])
    run = json.loads((tmp_path / "codesign.json").read_text())["runs"][0]
    assert run["loop_delay_count"] > 500 and run["fallback_events"] == 0 and run["commands_applied"] > 500
    doc, md = verdict_of(tmp_path, code)
    assert doc["verdict"] == "certified"
    assert run["loop_closed"] and run["loop_faults"] == "" and run["controller_status"] in ("ACTIVE", "SATURATED")
    assert run["data_timeout_s"] == doc["timeouts"]["data_s"] == pytest.approx(0.12)
    # the commands used sensor data older than 30 ms, and the vehicle measured them within the analysis' bound
    assert 0.03 < run["loop_delay_max_s"] <= doc["loop_delay"]["bound_s"]
    assert "| 120.00 ms (3 sensor periods" in md


def test_a_loop_that_never_closes_is_never_certified(tmp_path, monkeypatch):
    # the controller's fixed 30 ms limit of before: it never leaves INIT and the driver steers alone
    monkeypatch.setattr(runner, "data_timeout_ns", lambda sensor_period_ns: 30_000_000)
    doc, md = verdict_of(tmp_path, main([*SLOW_SENSOR, "--out", str(tmp_path)]))
    assert doc["verdict"] == "loop not closed" and doc["check"]["ok"]  # the gain alone would have passed
    run = doc["runs"][0]
    assert run["commands_applied"] == 0 and run["loop_delay_count"] == 0 and run["controller_status"] == "INIT"
    assert not run["loop_closed"] and not run["within_bound"] and not doc["bound_held"]
    assert "no command was applied" in run["loop_faults"] and "| NO: no command was applied" in md


def analyze_dbc(db, ids, bitrate, path, capsys):
    """``canhil bus analyze --check`` of ``db`` with some identifiers changed (the DBC written by cantools)."""
    db = copy.deepcopy(db)
    for name, frame_id in ids.items():
        db.get_message_by_name(name).frame_id = frame_id
    db.refresh()
    cantools.database.dump_file(db, str(path))
    capsys.readouterr()
    code = main(["bus", "analyze", "--bitrate", str(bitrate), "--check", "--json", str(path)])
    return code, json.loads(capsys.readouterr().out)


BEHIND = {"VDM_Sensors": 0x4F0, "LCC_Command": 0x4F1}  # the control frames behind most of the restbus


@pytest.fixture(scope="module")
def behind():
    net = Network.load(default_dbc_path(), get_preset("loaded")).with_ids(BEHIND)
    return net, codesign(net, law="lqr", manoeuvres=())


def test_the_priority_proposal_leaves_every_message_schedulable(behind, tmp_path, capsys):
    net, result = behind
    code, given = analyze_dbc(net.db, {}, 125_000, tmp_path / "given.dbc", capsys)
    late = {m["name"] for m in given["messages"] if not m["schedulable"]}
    assert code == 1 and late == set(BEHIND)  # both control frames can miss their 10 ms period here
    assert result.verdict == "infeasible"
    kinds = {p.kind: p for p in result.proposals}
    p = kinds["priorities"]
    assert p.feasible and set(p.details["changed_ids"]) <= set(BEHIND)
    ids = {name: new for name, (_, new) in p.details["changed_ids"].items()}
    code, moved = analyze_dbc(net.db, ids, 125_000, tmp_path / "moved.dbc", capsys)
    assert code == 0 and moved["schedulable"] is True  # every message meets its deadline, by the other path
    assert all(m["wcrt_s"] <= m["deadline_s"] for m in moved["messages"])
    for name in BEHIND:
        assert p.details["deadlines_s"][name] <= 0.01  # never later than the frame's own period
    again = loop_delay(p.network)  # independent re-analysis of the changed network
    assert again.bound_s == pytest.approx(p.delay.bound_s)
    assert stable_up_to(p.judgement.controller, 0.01, again.bound_s + 0.005)
    code, faster = analyze_dbc(net.db, {}, kinds["bitrate"].network.preset.bitrate, tmp_path / "b.dbc", capsys)
    assert kinds["bitrate"].feasible and code == 0  # the bit-rate proposal leaves no message late either
    event = kinds["event_triggered"]  # with the frames behind the restbus, the sensor frame stays late
    assert event.network is None and "VDM_Sensors" in next(iter(event.skipped.values()))


def test_the_codesign_command_writes_the_proposed_identifiers(tmp_path, capsys):
    code = main(["codesign", "--bus", "loaded", "--law", "lqr", "--sensor-id", "0x4F0", "--command-id", "0x4F1",
                 "--scenario", "slc", "--out", str(tmp_path)])
    doc, md = verdict_of(tmp_path, code)
    p = {x["kind"]: x for x in doc["proposals"]}["priorities"]
    assert p["feasible"] and p["all_schedulable"] and "priorities.dbc" in md
    capsys.readouterr()
    assert main(["bus", "analyze", "--bitrate", "125000", "--check", str(tmp_path / "priorities.dbc")]) == 0
    assert "schedulable: yes" in capsys.readouterr().out


def test_no_priority_proposal_when_no_order_meets_every_deadline():
    # restbus rates x 1.25: 94 % worst-case load, and no priority order lets every message meet its deadline
    net = Network.load(default_dbc_path(), get_preset("loaded").replace(load_scale=1.25))
    assert priority.optimal_order(proposals.deadlined(net), 125_000) is None
    result = codesign(net, law="lqr-paper", manoeuvres=())
    p = {x.kind: x for x in result.proposals}["priorities"]
    assert p.network is None and p.change == "no priority order lets every message of the bus meet its deadline"
    for p in result.proposals:  # nothing is offered that leaves a message late
        assert p.network is None or proposals.schedulable(p.network), p.change


def test_the_search_for_the_largest_tau_survives_a_solver_that_stops():
    # codesign's bisection for hinf-tracking (control frames at 0x5F1/0x5F2 on loaded) reaches this tau, where
    # CVXOPT stops with a ZeroDivisionError; the next solver decides, and its design passes the load-time check
    cf = design.synthesise("hinf-tracking", 0.0350924, VehicleParams())
    m = design_model(VehicleParams())
    reverify(cf, DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca))  # the LMIs in numpy, the real-loop margin
    assert cf.tau_max == 0.0350924 and cf.gamma is not None
