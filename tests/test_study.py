"""canhil sweep: rows reproducible on 1 and 4 workers, no point lost with a worker, --resume recomputes
nothing, failing points recorded, bad input one line."""

import dataclasses
import hashlib
import json
import os
import re
import signal

import distributed
import pytest

from canhil.bus.presets import get_preset
from canhil.cli import main
from canhil.codec.dbc import default_dbc_path
from canhil.codesign.network import Network, loop_delay
from canhil.ecu import runner as ecu_runner
from canhil.errors import InputError
from canhil.study import runner, space, stats, tasks

SETTINGS = runner.Settings(base_preset=get_preset("loaded").to_dict(), dbc=str(default_dbc_path()), duration_s=1.5)
RANGES = ["bitrate=125000,250000", "seed=1,2", "tau_s=0.03,0.04", "law=lqr", "lam=-1"]


def points(extra=()):
    return space.grid([space.parse_range(t) for t in (*RANGES, *extra)],
                      {"phasing": "random"})


def cluster(n):
    c = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                 dashboard_address="127.0.0.1:0", silence_logs=50)
    return c, distributed.Client(c)


@pytest.fixture(scope="module")
def four():
    c, client = cluster(4)
    yield client
    client.close()
    c.close()


@pytest.fixture(scope="module")
def reference(four, tmp_path_factory):
    out = tmp_path_factory.mktemp("four")
    outcome = runner.run_study(points(), four, SETTINGS, out, progress=False)
    runner.write_csv(outcome.rows, out / "results.csv")
    return out, outcome


def test_every_point_runs_with_its_inputs_and_metrics(reference):
    out, outcome = reference
    assert outcome.computed == 8 and outcome.failed == 0 and outcome.designs == 2
    for row in outcome.rows:
        assert row["error"] == ""
        assert row["law"] == "lqr" and row["controller_tau_s"] == row["tau_s"]
        assert 0 < row["loop_delay_max_s"] <= row["worst_loop_delay_s"]
        assert row["rms_yaw_error_deg_s"] > 0
    slow = [r for r in outcome.rows if r["bitrate"] == 125000]
    fast = [r for r in outcome.rows if r["bitrate"] == 250000]
    assert min(r["worst_loop_delay_s"] for r in slow) > max(r["worst_loop_delay_s"] for r in fast)
    assert len(list((out / "designs").glob("*.json"))) == 2  # cached by their inputs


def test_rows_are_the_same_bit_for_bit_on_one_worker(reference, tmp_path):
    out, _ = reference
    c, client = cluster(1)
    try:
        outcome = runner.run_study(points(), client, SETTINGS, tmp_path, progress=False)
    finally:
        client.close()
        c.close()
    runner.write_csv(outcome.rows, tmp_path / "results.csv")
    assert (tmp_path / "results.csv").read_bytes() == (out / "results.csv").read_bytes()


def test_a_killed_worker_loses_no_point(four, reference, tmp_path):
    out, _ = reference
    killed = []

    def kill_busy_worker(row):
        if killed:
            return
        busy = [addr for addr, keys in four.processing().items() if keys]
        pids = four.run(os.getpid, workers=busy[:1])
        for pid in pids.values():
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    outcome = runner.run_study(points(), four, SETTINGS, tmp_path, progress=False, on_row=kill_busy_worker)
    assert killed, "no worker was busy when the first row came back"
    runner.write_csv(outcome.rows, tmp_path / "results.csv")
    assert (tmp_path / "results.csv").read_bytes() == (out / "results.csv").read_bytes()


def test_resume_recomputes_nothing_that_was_done(four, reference, tmp_path):
    out, _ = reference
    again = runner.run_study(points(), four, SETTINGS, out, resume=True, progress=False)
    assert again.computed == 0 and again.reused == 8 and again.designs == 0
    victim = sorted((out / "points").glob("*.json"))[0]
    victim.unlink()
    more = runner.run_study(points(["vx=30,25"]), four, SETTINGS, out, resume=True, progress=False)
    assert more.reused == 7 and more.computed == 9  # the deleted point and the 8 new vx = 25 points
    assert victim.exists()


def test_a_failing_point_is_recorded_and_the_study_goes_on(four, tmp_path):
    pts = space.grid([space.parse_range("law=hinf"), space.parse_range("tau_s=0.03,0.5")])  # no LMI solution at 0.5 s
    outcome = runner.run_study(pts, four, SETTINGS, tmp_path, progress=False)
    ok, bad = outcome.rows
    assert ok["error"] == "" and "DesignError" in bad["error"] and outcome.failed == 1


def test_sweep_command_on_an_existing_scheduler(four, tmp_path, capsys):
    assert main(["sweep", "--scheduler", four.scheduler.address, "--samples", "6", "--seed", "3",
                 "--param", "mu=0.3:1.0", "--param", "lam=-1:1", "--param", "law=hinf,lqr",
                 "--duration", "1.5", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["points"] == 6 and summary["computed"] == 6 and summary["mode"] == "random sample"
    inputs = summary["inputs"]
    assert inputs["duration_s"] == 1.5 and inputs["base_preset"]["name"] == "loaded"
    assert inputs["dbc_sha256"] == hashlib.sha256(default_dbc_path().read_bytes()).hexdigest()
    mc = summary["monte_carlo"]["within_and_not_oscillating"]
    assert mc["of"] == 6 and mc["wilson95"][0] <= mc["fraction"] <= mc["wilson95"][1]
    lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(lines) == 7 and lines[0].startswith("index,key,bitrate")
    assert {p.name for p in (tmp_path / "figures").iterdir()} == {
        "tracking_vs_network.png", "certified_vs_measured.png", "pareto.png"}


def test_random_sample_is_reproducible_and_grid_is_complete():
    ranges = [space.parse_range("mu=0.3:1.0"), space.parse_range("seed=0:1000"), space.parse_range("law=hinf,lqr")]
    a, b = space.sample(ranges, 20, 7), space.sample(ranges, 20, 7)
    assert a == b and a != space.sample(ranges, 20, 8)
    assert all(0.3 <= p["mu"] <= 1.0 and 0 <= p["seed"] <= 1000 for p in a)
    g = space.grid([space.parse_range("mu=0.3:0.9:4"), space.parse_range("law=hinf,lqr")])
    assert [p["mu"] for p in g[::2]] == [0.3, 0.5, 0.7, 0.9] and len(g) == 8
    assert len({space.point_key(p, SETTINGS.key_inputs()) for p in g}) == 8


@pytest.mark.parametrize("text, message", [
    ("nosuch=1,2", "unknown parameter 'nosuch'"),
    ("mu=", "empty range"),
    ("mu=0.9:0.3:4", "empty range"),
    ("mu=0.3:0.9:0", "empty range"),
    ("bitrate=fast", "is not a int"),
    ("law=hinf,nosuch", "must be one of"),
])
def test_bad_ranges_are_one_line_errors(text, message, capsys, tmp_path):
    with pytest.raises(InputError, match=message):
        space.parse_range(text)
    assert main(["sweep", "--param", text, "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_grid_needs_a_count():
    with pytest.raises(InputError, match="lo:hi:n"):
        space.grid([space.parse_range("mu=0.3:0.9")])


def test_unreachable_scheduler_is_a_one_line_error(capsys, tmp_path):
    assert main(["sweep", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err and len(err.strip().splitlines()) == 1


def test_wilson_interval_known_values():
    lo, hi = stats.wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert stats.wilson(0, 5)[0] == 0.0 and stats.wilson(5, 5)[1] == 1.0


def test_load_scale_multiplies_the_restbus_rates():
    preset = get_preset("loaded")
    base = loop_delay(Network.load(default_dbc_path(), preset)).budget
    doubled = loop_delay(Network.load(default_dbc_path(), preset.replace(load_scale=0.5))).budget
    own = 3 * 135 * 100 / 125_000  # the three control frames: 135 worst-case bits every 10 ms
    assert doubled.utilization - own == pytest.approx((base.utilization - own) / 2, rel=1e-9)


def slow_sensor_row(duration_s=1.5):
    """One point with 40 ms sensor frames on the ideal bus, the packaged hinf: its row, computed in this process."""
    base = get_preset("ideal")
    [point] = space.grid([space.parse_range("sensor_period_s=0.04")], {"bitrate": base.bitrate})
    return tasks.run_task(point, None, base.to_dict(), str(default_dbc_path()), duration_s)


def test_a_slow_sensor_point_closes_its_loop_and_its_row_says_so():
    row = slow_sensor_row()
    assert row["error"] == "" and row["certified"] and row["loop_closed"] and row["loop_faults"] == ""
    assert row["loop_delay_count"] > 100 and row["commands_applied"] > 100
    assert row["controller_status"] in ("ACTIVE", "SATURATED") and row["data_timeout_s"] == pytest.approx(0.12)


def test_a_point_whose_loop_never_closes_is_not_certified(monkeypatch):
    monkeypatch.setattr(ecu_runner, "data_timeout_ns", lambda sensor_period_ns: 30_000_000)  # the old fixed limit
    row = slow_sensor_row()
    assert row["error"] == "" and row["real_loop_margin_s"] >= row["real_loop_required_s"]  # the gain would pass
    assert not row["certified"] and not row["loop_closed"] and "no command was applied" in row["loop_faults"]
    assert row["loop_delay_count"] == 0 and row["commands_applied"] == 0 and row["controller_status"] == "INIT"
    closed = stats.monte_carlo([row])
    assert closed["loop_closed"]["count"] == 0 and closed["closed_within_and_not_oscillating"]["count"] == 0


def test_rows_record_the_study_inputs_and_the_control_frames_response_times(reference, capsys):
    out, outcome = reference
    digest = hashlib.sha256(default_dbc_path().read_bytes()).hexdigest()
    wcrt = {}
    for bitrate in (125000, 250000):  # the analysis of the DBC by canhil bus analyze, another path
        capsys.readouterr()
        assert main(["bus", "analyze", "--bitrate", str(bitrate), "--json", str(default_dbc_path())]) == 0
        wcrt[bitrate] = {m["name"]: m["wcrt_s"] for m in json.loads(capsys.readouterr().out)["messages"]}
    for row in outcome.rows:
        assert row["duration_s"] == 1.5 and row["base_preset"] == "loaded" and row["dbc_sha256"] == digest
        assert row["sensor_wcrt_s"] == pytest.approx(wcrt[row["bitrate"]]["VDM_Sensors"])
        assert row["command_wcrt_s"] == pytest.approx(wcrt[row["bitrate"]]["LCC_Command"])
        assert row["loop_closed"] and row["certified"] and row["controller_status"] in ("ACTIVE", "SATURATED")
        assert row["commands_applied"] >= row["loop_delay_count"] > 100
    recorded = json.loads((out / runner.MANIFEST).read_text())
    assert recorded["duration_s"] == 1.5 and recorded["dbc_sha256"] == digest
    assert recorded["base_preset"] == json.loads(json.dumps(SETTINGS.base_preset))
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    for column in ("duration_s", "base_preset", "dbc_sha256", "sensor_wcrt_s", "command_wcrt_s", "commands_applied",
                   "controller_status", "loop_closed"):
        assert column in header


def other_dbc(tmp_path):
    path = tmp_path / "other.dbc"
    path.write_text(default_dbc_path().read_text() + "\n")  # the same messages, other bytes
    return str(path)


@pytest.mark.parametrize("change, message", [
    ({"duration_s": 2.0}, "--duration 1.5 s, not 2 s"),
    ({"duration_s": None}, "--duration 1.5 s, not unset"),
    ({"base_preset": {**SETTINGS.base_preset, "jitter_us": 100.0}},
     "base preset 'loaded' with jitter_us 0, not 100.0"),
    ({"base_preset": get_preset("ideal").to_dict()}, "--bus 'loaded', not 'ideal'"),
    ({"dbc": other_dbc}, "a DBC of other content"),
])
def test_resume_refuses_a_study_of_other_inputs(four, reference, tmp_path, change, message):
    out, _ = reference
    changes = {k: v(tmp_path) if callable(v) else v for k, v in change.items()}
    settings = dataclasses.replace(SETTINGS, **changes)
    before = sorted(p.name for p in (out / "points").iterdir())
    with pytest.raises(InputError, match=re.escape(message)):
        runner.run_study(points(), four, settings, out, resume=True, progress=False)
    assert sorted(p.name for p in (out / "points").iterdir()) == before  # nothing computed, nothing reused
    assert json.loads((out / runner.MANIFEST).read_text())["duration_s"] == 1.5
    # and no row of the study stands for a point of the other one
    assert {space.point_key(p, settings.key_inputs()) for p in points()}.isdisjoint(
        {space.point_key(p, SETTINGS.key_inputs()) for p in points()})


def test_sweep_resume_with_another_duration_is_a_one_line_error(four, tmp_path, capsys):
    common = ["sweep", "--scheduler", four.scheduler.address, "--param", "law=lqr", "--out", str(tmp_path)]
    assert main([*common, "--duration", "1.0"]) == 0
    capsys.readouterr()
    assert main([*common, "--duration", "1.5", "--resume"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"canhil sweep: error: --resume: the study in {tmp_path} was run with --duration 1 s, not 1.5 s "
                   "(resume with the same inputs, or use another --out)"]
    assert main([*common, "--duration", "1.5", "--json"]) == 0  # without --resume: a new study, computed
    summary = json.loads(capsys.readouterr().out)
    assert summary["computed"] == 1 and summary["reused"] == 0 and summary["inputs"]["duration_s"] == 1.5
