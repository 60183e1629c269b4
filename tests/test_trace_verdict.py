"""The trace review's verdict on logs of real runs, against what the run itself measured.

Each run is ``canhil sim`` on the loaded bus (a few tenths of a second each); the references are the run's own
summary (its loop delays, its SecOC receiver's counts, its bus-offs and fallbacks) and the paper's oscillation
measure on the run's 1 ms series, never the review's own numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from canhil.bus.presets import get_preset
from canhil.cli import main
from canhil.codec import load_database
from canhil.control.law import default_controller_path, load_controller
from canhil.control.measures import fyf_oscillation
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.hil import verdict as hil_verdict
from canhil.trace import review as review_module
from canhil.trace.reader import LogReader
from canhil.trace.review import VEHICLE_COMMAND_TIMEOUT_S, Limits, Reviewer
from canhil.vehicle.manoeuvres import get_manoeuvre

REPO = Path(__file__).resolve().parents[1]
CONTROLLERS = REPO / "src" / "canhil" / "controllers"
KEY = "2b7e151628aed2a6abf7158809cf4f3c"


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def sim(capsys, folder: Path, name: str, *args: str) -> tuple[Path, Path, dict]:
    """A ``canhil sim`` run on the loaded bus with its trace and summary."""
    log, summary = folder / f"{name}.log", folder / f"{name}.json"
    code, _, _ = run_cli(capsys, "sim", "--bus", "loaded", "--trace", log, "--summary", summary, *args)
    assert code == 0
    return log, summary, json.loads(summary.read_text())


def review(capsys, log: Path, summary: Path, *args: str) -> tuple[int, dict]:
    code, out, _ = run_cli(capsys, "trace", "review", log, "--summary", summary, "--json", *args)
    return code, json.loads(out)


def checks(result: dict) -> dict[str, dict]:
    return {c["name"]: c for c in result["verdict"]["checks"]}


@pytest.fixture(scope="module")
def key_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("keys") / "keys.toml"
    path.write_text(f'LCC_Command = "{KEY}"\n')
    path.chmod(0o600)
    return path


def test_sim_and_review_report_the_same_loop_delay_figures(tmp_path, capsys):
    """The paper-tuned LQR's delays on the loaded bus are bimodal (12.7 and 15.4 ms): two definitions of the
    median gave 13.48 ms (the run) and 14.40 ms (the review)."""
    log, summary, run = sim(capsys, tmp_path, "lqr", "--law", "lqr-paper")
    _, r = review(capsys, log, summary)
    d, ecu = r["loop_delay_s"], run["loop_delay_s"]
    assert d["count"] == ecu["count"] > 500
    assert (d["min"], d["median"], d["p99"], d["max"]) == (ecu["min_s"], ecu["median_s"], ecu["p99_s"], ecu["max_s"])
    assert d["mean"] == ecu["mean_s"]


def test_the_paper_lqr_limit_cycle_fails_the_review_with_the_oscillation_named_and_hinf_passes(tmp_path, capsys):
    log, summary, _ = sim(capsys, tmp_path, "lqr", "--law", "lqr-paper")
    code, r = review(capsys, log, summary, "--controller", CONTROLLERS / "lqr-paper.json")
    assert code == 3 and not r["verdict"]["passed"]
    verdict = checks(r)
    assert verdict["no_oscillation"]["status"] == "failed" and verdict["no_oscillation"]["value"] > 300
    assert verdict["no_saturation_after_steering"]["status"] == "failed"
    assert r["oscillation"]["fyf_hf_peak_hz"] == pytest.approx(5.3, abs=0.3)
    # what a clamping law always meets still holds: the verdict fails on the oscillation alone
    assert all(verdict[n]["status"] == "passed" for n in ("loop_closed", "loop_delay_bound", "limits_respected"))
    code, out, _ = run_cli(capsys, "trace", "review", log, "--summary", summary, "--controller",
                           CONTROLLERS / "lqr-paper.json")
    assert code == 3 and "verdict: FAIL" in out and "Fyf oscillates after the steering" in out

    log, summary, _ = sim(capsys, tmp_path, "hinf", "--law", "hinf")
    code, r = review(capsys, log, summary, "--controller", CONTROLLERS / "hinf.json")
    assert code == 0 and r["verdict"]["passed"] and r["verdict"]["reasons"] == []
    assert {c["status"] for c in r["verdict"]["checks"]} == {"passed"}


@pytest.mark.parametrize("law", ["lqr-paper", "hinf-tracking"])
def test_the_review_oscillation_agrees_with_the_paper_measure_of_the_same_run(tmp_path, law):
    """The review's 10 ms samples of FyfActual against the paper's measure on the run's 1 ms series of Fyf:
    within 5 % + 1 N (lqr-paper rings at ~345 N RMS, hinf-tracking leaves ~12 N)."""
    cf = load_controller(default_controller_path(law))
    trace = tmp_path / "run.log"
    vehicle = VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("loaded"), trace=trace, record=True,
                          u_max=cf.u_max)
    result = simulate(vehicle, ControllerSpec(controller=cf))
    series = {k: np.asarray(v) for k, v in result.series.items()}
    paper = fyf_oscillation(series["t"], series["fyf"], series["steer_request"])
    reviewer = Reviewer(load_database(), bitrate=125_000, limits=Limits(cf.tau_max, cf.u_max))
    reviewer.add_all(LogReader(trace))
    osc = reviewer.result()["oscillation"]
    assert osc["samples"] == 600 and osc["sample_period_s"] == pytest.approx(0.01)
    assert osc["fyf_hf_rms_n"] == pytest.approx(paper.rms_n, rel=0.05, abs=1.0)
    assert osc["window_s"][0] == pytest.approx(paper.window_s[0], abs=0.011)


def test_bus_offs_on_the_loaded_bus_are_flagged_and_bit_errors_are_not(tmp_path, capsys):
    """The errors of one bus-off come up to 6.4 ms apart on the loaded bus (higher-priority frames win the
    bus between the retransmissions), beyond the fixed 5 ms gap: 0 bus-offs were suspected of 28."""
    log, summary, run = sim(capsys, tmp_path, "busoff", "--attack", "busoff:1-4")
    _, r = review(capsys, log, summary, "--controller", CONTROLLERS / "hinf.json")
    ids = r["intrusion"]
    assert ids["bus_off_suspected"] == run["bus_off_events"]["LCC"] == 28
    assert ids["burst_gap"]["derived_from_bus"]
    flagged = [b for b in ids["error_burst_list"] if b["bus_off_suspected"]]
    assert flagged and all("LCC_Command" in b["overdue"] for b in flagged[:-1])  # the last ends with the attack
    assert max(b["max_gap_s"] for b in flagged) > 0.006  # what the fixed gap split
    # the loop was broken: the vehicle fell back as often as the run says, and the verdict says so
    assert r["fallback"]["events"] == run["fallback_events"]["vehicle"] >= 1
    assert checks(r)["no_fallback"]["status"] == "failed" and not r["verdict"]["passed"]

    presets = tmp_path / "noisy.toml"
    presets.write_text('[noisy]\nbitrate = 125000\nrestbus = true\nphasing = "synchronous"\nseed = 1\n'
                       'payload = "random"\nbit_error_rate = 3e-4\n')
    log, summary, run = sim(capsys, tmp_path, "noisy", "--bus", "noisy", "--presets", presets)
    _, r = review(capsys, log, summary)
    assert r["error_frames"] == run["error_frames"] > 100 and "bus_off_events" not in run
    assert r["intrusion"]["bus_off_suspected"] == 0 and r["intrusion"]["error_bursts"] > 50
    _, clean, run = sim(capsys, tmp_path, "clean")
    _, r = review(capsys, tmp_path / "clean.log", clean)
    assert r["error_frames"] == run["error_frames"] == 0 and r["intrusion"]["bus_off_suspected"] == 0


def test_a_defended_injection_passes_and_the_forgeries_are_security_findings(tmp_path, capsys, key_file):
    """SecOC rejects the injected commands (FyfDemand 3000 N): the review judged the controller by them."""
    log, summary, run = sim(capsys, tmp_path, "inj", "--secoc", key_file, "--attack", "injection:2-3")
    code, r = review(capsys, log, summary, "--secoc", key_file, "--controller", CONTROLLERS / "hinf.json")
    assert code == 0 and r["verdict"]["passed"], r["verdict"]["reasons"]
    assert r["saturation"]["max_abs_fyf_demand"] < 1125
    rejected = run["secoc"]["rejected"]
    assert r["intrusion"]["mac_failures"]["LCC_Command"] == {k: v for k, v in rejected.items() if v} == {"mac": 100}
    command = next(m for m in r["messages"] if m["name"] == "LCC_Command")
    # the 100 forgeries and the first frame, on which the review synchronised its freshness value
    assert command["secoc_unused"] == 101 and command["e2e"] == {} and command["count"] == 599
    assert r["loop_delay_s"]["count"] == run["loop_delay_s"]["count"]
    assert r["loop_delay_s"]["median"] == run["loop_delay_s"]["median_s"]
    assert any("SecOC rejected 100 frames" in a for a in r["intrusion"]["alerts"])
    code, _, err = run_cli(capsys, "trace", "review", log, "--summary", summary, "--secoc", key_file, "--strict",
                           "--controller", CONTROLLERS / "hinf.json")
    assert code == 1 and "SecOC verification failed" in err  # --strict: the forgeries give a non-zero exit


def test_replays_older_than_256_frames_are_stale_in_the_review_as_in_the_vehicle(tmp_path, capsys, key_file):
    log, summary, run = sim(capsys, tmp_path, "replay", "--secoc", key_file, "--attack", "replay:4-5")
    code, r = review(capsys, log, summary, "--secoc", key_file)
    sent = run["attacks"][0]["frames_sent"]
    assert code == 0 and run["secoc"]["rejected"]["stale"] == sent == 100  # replays of frames from t = 0 on
    assert r["intrusion"]["mac_failures"]["LCC_Command"] == {"stale": sent}


def test_a_log_captured_mid_run_synchronises_its_freshness_and_shows_no_mac_failure(tmp_path, capsys, key_file):
    log, summary, _ = sim(capsys, tmp_path, "long", "--secoc", key_file, "--duration", "15")
    tail = tmp_path / "tail.log"  # from 12 s on: the freshness is past 1200, beyond a 1024 window from 0
    tail.write_text("".join(line for line in log.read_text().splitlines(keepends=True)
                            if float(line[1:line.index(")")]) >= 12.0))
    code, r = review(capsys, tail, summary, "--secoc", key_file, "--controller", CONTROLLERS / "hinf.json",
                     "--strict")
    ids = r["intrusion"]
    assert code == 0 and ids["mac_failures"] == {"LCC_Command": {}}
    assert ids["secoc_sync"]["LCC_Command"] == {"synchronised": True, "freshness": 1202, "frames_before": 1}
    assert r["loop_delay_s"]["count"] == ids["secoc_accepted"]["LCC_Command"] == 299 and r["verdict"]["passed"]


def test_a_key_file_without_the_secured_message_is_refused(tmp_path, capsys):
    log, summary, _ = sim(capsys, tmp_path, "plain", "--duration", "0.5")
    keys = tmp_path / "other.toml"
    keys.write_text(f'VDM_Sensors = "{KEY}"\n')
    keys.chmod(0o600)
    code, _, err = run_cli(capsys, "trace", "review", log, "--secoc", keys)
    assert code == 1 and f"{keys}: no key for LCC_Command" in err and "Traceback" not in err
    code, _, err = run_cli(capsys, "sim", "--duration", "0.5", "--secoc", keys)
    assert code == 1 and f"{keys}: no key for LCC_Command" in err  # as sim refuses it


def test_the_fallback_timeout_is_the_vehicle_ecus_and_the_loop_closed_share_the_hil_verdicts():
    assert VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("loaded")).command_timeout_s == \
        VEHICLE_COMMAND_TIMEOUT_S
    assert review_module.LOOP_CLOSED_FRACTION == hil_verdict.LOOP_CLOSED_FRACTION
