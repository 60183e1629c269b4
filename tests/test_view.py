"""The live view without a browser: bounded memory, a tap that changes nothing, controls that act as the command
line's options do, the server's API and its token."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import urllib.error
import urllib.request

import pytest

from canhil.bus.presets import get_preset
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.faults import FaultPlan
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.errors import InputError, ViewError
from canhil.secure.attacks import AttackSpec
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.view.link import MAX_BACKLOG, Link, ViewServer, is_loopback, parse_address, unpack
from canhil.view.store import DELAY, HISTORY, RECENT, ROW, RunStore, Series
from canhil.view.tap import ViewTap

HOUR_ROWS = 360_000  # an hour of 10 ms rows


def _specs(**vehicle) -> tuple[VehicleSpec, ControllerSpec]:
    v = VehicleSpec(scenario=get_manoeuvre("dlc"), preset=get_preset("loaded"), **vehicle)
    return v, ControllerSpec(controller=load_controller(default_controller_path("hinf")))


def _unpacked(got: list[dict], key: str) -> list[tuple]:
    """The rows (``key`` "rows") or delays ("delays") of the messages a tap sent, unpacked."""
    width = len(ROW) if key == "rows" else len(DELAY)
    return [r for m in got if key in m for r in unpack(m[key], width)]


def _drained_link() -> tuple[Link, list[dict], threading.Thread]:
    """A link whose far end a thread reads into a list of messages (as the server would)."""
    rows_r, rows_w = os.pipe()
    ctl_r, _ctl_w = os.pipe()
    got: list[dict] = []

    def read() -> None:
        with os.fdopen(rows_r, "rb") as f:
            for line in f:
                if line.strip():
                    got.append(json.loads(line))

    th = threading.Thread(target=read)
    th.start()
    return Link(rows_w, ctl_r), got, th


# -- memory ---------------------------------------------------------------------------------------------------
def test_an_hour_of_rows_and_delays_stays_in_bounded_memory_and_the_history_spans_the_run():
    store = RunStore()
    store.take({"meta": {"delay_bound_s": 0.02}})
    for i in range(HOUR_ROWS // 100):  # batches as the tap sends them
        rows = [[(100 * i + k) * 0.01, *([0.0] * (len(ROW) - 1))] for k in range(100)]
        store.take({"rows": rows, "delays": [[r[0], 0.013] for r in rows]})
    assert store.rows.count == HOUR_ROWS
    assert store.rows.held() <= RECENT + HISTORY + 1
    assert store.delays.held() <= RECENT + HISTORY + 1
    whole = store.rows.since(-1)
    assert len(whole) <= RECENT + HISTORY
    assert whole[0][0] == 0 and whole[-1][0] == HOUR_ROWS - 1  # from the first row to the last
    assert sum(store.histogram.counts) == HOUR_ROWS  # every delay counted, none kept
    assert len(store.histogram.counts) < 100


def test_a_reader_gets_the_points_after_its_last_one_at_full_resolution_while_the_ring_holds_them():
    s = Series(("t",), recent=10, history=4)
    for i in range(25):
        s.add((i,))
    assert [n for n, _ in s.since(20)] == [21, 22, 23, 24]
    older = [n for n, _ in s.since(-1)]
    assert older[-10:] == list(range(15, 25)) and all(n % s.stride == 0 for n in older[:-10])
    assert s.since(24) == []


def test_a_server_that_reads_nothing_costs_the_loop_a_bounded_backlog_and_dropped_batches_not_a_wait():
    rows_r, rows_w = os.pipe()
    link = Link(rows_w, None)
    batch = {"rows": [[0.0] * len(ROW)] * 200}
    for _ in range(2000):  # ~8 MB: more than the pipe and the backlog together
        link.send(batch)
    assert link.dropped > 0
    assert len(link._backlog) <= MAX_BACKLOG
    os.close(rows_r)
    link.send(batch)  # the server went away: the loop goes on
    assert link.broken
    link.close()


# -- the tap --------------------------------------------------------------------------------------------------
def test_the_tap_changes_nothing_the_run_computes_and_sees_every_loop_delay():
    vehicle, controller = _specs()
    plain = simulate(vehicle, controller).summary
    link, got, th = _drained_link()
    tap = ViewTap(link, command="sim", speed=0)
    tapped = simulate(vehicle, controller, attach=tap.attach).summary
    so_far = tap.summary_so_far()  # at the end: what the page showed last before the command's own summary
    tap.finish(tapped)
    link.close()
    th.join()
    assert tapped == plain
    assert set(so_far) <= set(plain)  # the command's keys (it adds the budget's figures at the end)
    for key in ("rms_yaw_error_deg_s", "max_abs_fyf_n", "loop_delay_s", "frames", "duration_s"):
        assert so_far[key] == plain[key], key
    # the tap reads the vehicle ECU: the controller's findings join at the end
    assert so_far["e2e_errors"] == {"received_by_vehicle": plain["e2e_errors"]["received_by_vehicle"]}
    assert so_far["bus_load"] == {**plain["bus_load"]}  # the peak kept by the tap is the windows' peak
    rows = _unpacked(got, "rows")
    # unpaced: a row every fifth sensor period, t = 0, 0.05, ... 10.00 (the end included)
    assert len(rows) == round(vehicle.duration_ns / 50_000_000) + 1
    assert rows[100][0] == 5.0 and rows[100][ROW.index("status")] == 1  # t, and the controller steering
    assert all(r[ROW.index("bus_load")] is None for r in rows[:2]) and rows[100][ROW.index("bus_load")] > 0.5
    delays = _unpacked(got, "delays")
    assert len(delays) == plain["loop_delay_s"]["count"]
    assert max(d[1] for d in delays) == pytest.approx(plain["loop_delay_s"]["max_s"], abs=1e-9)
    assert got[-1] == {"final": json.loads(json.dumps(plain))}
    assert got[0]["meta"]["u_max_n"] == controller.controller.u_max


def _changed_at(changes):
    """An attach that makes ``changes`` [(t_s, fn(veh))] at their emulated times, as the tap's controls do."""
    def attach(clock, veh):
        for t_s, fn in changes:
            clock.call_at(round(t_s * 1e9), lambda fn=fn: fn(veh), priority=5)
    return attach


def test_an_attack_started_and_stopped_while_running_is_the_attack_the_command_line_schedules():
    vehicle, controller = _specs()
    vehicle.attacks = (AttackSpec.parse("injection:2-3"),)
    planned = simulate(vehicle, controller).summary
    vehicle.attacks = ()
    live = simulate(vehicle, controller, attach=_changed_at([
        (2.0, lambda veh: veh.start_attack(AttackSpec.parse("injection:2-10"))),
        (3.0, lambda veh: veh.stop_attack("injection"))])).summary
    assert [a["action"] for a in live.pop("actions")] == ["start attack", "stop attack"]
    assert live == planned
    assert planned["attacks"] == [{"attack": "injection:2-3", "frames_sent": planned["attacks"][0]["frames_sent"]}]


def test_a_fault_started_and_stopped_while_running_is_the_fault_the_command_line_schedules():
    # a control acts after the samples of its instant: started at 1.0 and stopped at 1.5, it corrupts the frames
    # sampled at 1.01 .. 1.50, as a fault from 1.005 to 1.505 does
    vehicle, controller = _specs(faults=FaultPlan.parse(["VDM_Sensors:crc:1.005-1.505"]))
    planned = simulate(vehicle, controller).summary
    vehicle, controller = _specs()
    live = simulate(vehicle, controller, attach=_changed_at([
        (1.0, lambda veh: veh.start_fault("VDM_Sensors", "crc")),
        (1.5, lambda veh: veh.stop_fault("VDM_Sensors", "crc"))])).summary
    assert live.pop("actions") == [{"t_s": 1.0, "action": "start fault", "what": "VDM_Sensors:crc"},
                                   {"t_s": 1.5, "action": "stop fault", "what": "VDM_Sensors:crc"}]
    assert live == planned
    assert sum(planned["e2e_errors"]["received_by_controller"].get("VDM_Sensors", {}).values()) > 0


def test_a_fault_on_a_message_the_vehicle_does_not_send_is_refused_by_name():
    vehicle, controller = _specs()
    errors = []

    def bad(veh):
        try:
            veh.start_fault("LCC_Command", "crc")
        except InputError as exc:
            errors.append(str(exc))

    simulate(vehicle, controller, attach=_changed_at([(1.0, bad)]))
    assert errors and "LCC_Command" in errors[0]


def test_the_restbus_scaled_while_running_sends_each_message_at_the_new_rate_from_then_on():
    vehicle, controller = _specs(duration_s=4.0)
    base = simulate(vehicle, controller).summary["frames"]
    live = simulate(vehicle, controller, attach=_changed_at([(2.0, lambda veh: veh.scale_restbus(1.25))])).summary
    # by hand: a message of period P sends 2/P frames in the first 2 s and 2/(P/1.25) in the last 2 s: 1.125x
    # (x1.25 keeps the loaded bus below 100 %: x2 would starve the lowest priorities, which then send nothing)
    restbus = [m for m in base if not m.startswith(("VDM_", "LCC_"))]
    assert restbus
    for name in restbus:
        assert live["frames"][name] == pytest.approx(1.125 * base[name], abs=1.5), name
    assert live["actions"] == [{"t_s": 2.0, "action": "scale restbus", "what": "1.25"}]


# -- the server -----------------------------------------------------------------------------------------------
def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.loads(r.read())


def _post(url: str, body: dict, token: str | None) -> tuple[int, dict]:
    headers = {"Content-Type": "application/json", **({"X-Canhil-Token": token} if token is not None else {})}
    req = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_the_server_answers_summary_and_series_and_takes_controls_only_with_the_token(capsys):
    server = ViewServer("127.0.0.1:0", "sim")
    try:
        printed = capsys.readouterr().err
        assert f"{server.url}?token={server.token}" in printed and server.url.startswith("http://127.0.0.1:")
        link = server.link
        link.send({"meta": {"command": "sim", "delay_bound_s": 0.025}})
        link.send({"rows": [[0.01 * i, *([0.5] * (len(ROW) - 1))] for i in range(50)],
                   "delays": [[0.01, 0.013]], "summary": {"rms_yaw_error_deg_s": 1.5}})
        link.drain()
        for _ in range(100):
            series = _get(server.url + "api/series?since=-1&delays_since=-1")
            if series["rows"]["count"] == 50:
                break
        assert series["rows"]["columns"]["t"][-1] == pytest.approx(0.49)
        assert series["delays"]["columns"]["delay_s"] == [0.013]
        assert _get(server.url + "api/series?since=45")["rows"]["columns"]["t"] == pytest.approx(
            [0.46, 0.47, 0.48, 0.49])
        assert _get(server.url + "api/summary") == {"rms_yaw_error_deg_s": 1.5}
        assert _get(server.url + "api/state")["controls"] is False  # a second browser without the token
        assert _get(server.url + f"api/state?token={server.token}")["controls"] is True
        control = {"do": "attack", "kind": "injection", "on": True}
        assert _post(server.url + "api/control", control, None)[0] == 403
        assert _post(server.url + "api/control", control, "wrong")[0] == 403
        assert link.receive() == []
        assert _post(server.url + "api/control", {"do": "reboot"}, server.token)[0] == 400
        status, _ = _post(server.url + "api/control", control, server.token)
        assert status == 202
        for _ in range(100):
            got = link.receive()
            if got:
                break
            threading.Event().wait(0.02)
        assert got == [control]
        link.final({"rms_yaw_error_deg_s": 1.25})
        for _ in range(100):
            if _get(server.url + "api/state")["final"]:
                break
        assert _get(server.url + "api/summary") == {"rms_yaw_error_deg_s": 1.25}
        assert _post(server.url + "api/control", control, server.token)[0] == 409  # the run is over
        with urllib.request.urlopen(server.url, timeout=10) as r:
            page = r.read().decode()
        assert "/static/uPlot.iife.min.js" in page and "http" not in page.split("<body>")[0].replace(
            "https://", "")  # nothing from outside the server
    finally:
        server.close()
    assert server.process.returncode == 0


def test_a_taken_port_and_a_bad_address_are_one_line_errors():
    server = ViewServer("0", "sim")
    try:
        port = int(server.url.rsplit(":", 1)[1].strip("/"))
        with pytest.raises(ViewError, match=f"cannot listen on 127.0.0.1:{port}"):
            ViewServer(str(port), "sim")
    finally:
        server.close()
    for bad, why in (("99999", "within 0..65535"), ("host:", "whole number"), (":80", "expected")):
        with pytest.raises(InputError, match=why):
            parse_address(bad)
    assert parse_address("8050") == ("127.0.0.1", 8050, False)
    assert parse_address("[::1]:8050") == ("::1", 8050, True)
    # a host given that is not loopback gets the warning line (not bound here: traffic stays on this machine)
    assert [is_loopback(h) for h in ("127.0.0.2", "::1", "localhost", "0.0.0.0", "192.0.2.1", "example")] == [
        True, True, True, False, False, False]


def test_sim_with_a_view_prints_the_summary_it_prints_without_and_a_bad_port_is_one_line():
    cmd = [sys.executable, "-m", "canhil", "sim", "--duration", "2", "--json"]
    plain = subprocess.run(cmd, capture_output=True, text=True, check=True)
    viewed = subprocess.run([*cmd, "--view", "127.0.0.2:0", "--view-speed", "0", "--view-linger", "0"],
                            capture_output=True, text=True, timeout=120)
    assert viewed.returncode == 0, viewed.stderr
    assert json.loads(viewed.stdout) == json.loads(plain.stdout)
    assert "live view with controls at http://127.0.0.2:" in viewed.stderr
    assert "warning: the live view listens on 127.0.0.2" not in viewed.stderr  # loopback: no warning
    bad = subprocess.run([*cmd, "--view", "70000"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and bad.stderr.strip().splitlines() == [
        "canhil sim: error: --view '70000': the port must be within 0..65535 (0: any free port)"]


def test_a_vehicle_ecu_feeds_the_view_its_parent_serves_through_the_pipes_it_inherits():
    """What ``canhil run --view`` hands its vehicle process (``--view-fds``): the rows, then its summary."""
    rows_r, rows_w = os.pipe()
    ctl_r, ctl_w = os.pipe()
    cmd = [sys.executable, "-m", "canhil", "vehicle", "--interface", "virtual", "--channel", "canhil-view-fds",
           "--bus", "ideal", "--duration", "0.3", "--max-lateness", "1", "--law", "hinf", "--json",
           "--view-fds", f"{rows_w},{ctl_r}",
           "--view-bound", "0.02"]
    proc = subprocess.Popen(cmd, pass_fds=(rows_w, ctl_r), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    os.close(rows_w)
    os.close(ctl_r)
    with os.fdopen(rows_r, "rb") as f:
        got = [json.loads(line) for line in f if line.strip()]
    out, err = proc.communicate(timeout=120)
    os.close(ctl_w)
    assert proc.returncode == 0, err
    assert got[0]["meta"]["command"] == "run" and got[0]["meta"]["mode"] == "real-time"
    assert got[0]["meta"]["delay_bound_s"] == 0.02 and got[0]["meta"]["controls"]["pause"] is False
    assert len(_unpacked(got, "rows")) == 31  # 0.3 s of 10 ms rows, from 0 to 0.3 s
    assert got[-1] == {"summary": json.loads(out)}  # not final: canhil run sends the merged summary last
    assert "live view" not in err  # the parent serves it and prints its address


def _serving(argv: list[str]) -> tuple[subprocess.Popen, str, str]:
    """A command with ``--view 0`` running: the process, its address and its token."""
    proc = subprocess.Popen([sys.executable, "-m", "canhil", *argv, "--view", "0", "--view-linger", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:
        if "live view with controls at " in line:
            url, _, token = line.split(" at ", 1)[1].strip().partition("?token=")
            return proc, url, token
    raise AssertionError(f"no view address: {proc.communicate()}")


def _wait_final(url: str) -> None:
    for _ in range(600):
        if _get(url + "api/state")["final"]:
            return
        threading.Event().wait(0.1)
    raise AssertionError("the run did not end")


def test_a_paused_replay_of_a_virtual_time_run_stops_the_run_and_both_are_in_its_summary(tmp_path):
    proc, url, token = _serving(["sim", "--duration", "4", "--view-speed", "2", "--json"])
    try:
        for _ in range(300):
            if _get(url + "api/series?since=-1")["rows"]["count"] > 50:
                break
            threading.Event().wait(0.05)
        assert _post(url + "api/control", {"do": "pause", "on": True}, token)[0] == 202
        for _ in range(100):
            if _get(url + "api/state")["paused"]:
                break
            threading.Event().wait(0.05)
        held = _get(url + "api/series?since=-1")["rows"]["count"]
        threading.Event().wait(1.0)  # 2 s of the run at 2x, had it not been paused
        assert _get(url + "api/series?since=-1")["rows"]["count"] <= held + 5  # one batch in flight at most
        assert _post(url + "api/control", {"do": "pause", "on": False}, token)[0] == 202
        _wait_final(url)
        summary = _get(url + "api/summary")
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=60)
    printed = json.loads(out)
    assert summary == json.loads(json.dumps(printed))
    assert [a["action"] for a in printed["actions"]] == ["pause", "resume"]
    assert printed["actions"][0]["t_s"] == printed["actions"][1]["t_s"]  # no emulated time passed meanwhile


def test_a_log_replayed_in_the_view_ends_with_the_review_of_the_same_log(tmp_path):
    log, summary = tmp_path / "run.log", tmp_path / "run.json"
    subprocess.run([sys.executable, "-m", "canhil", "sim", "--duration", "2", "--trace", str(log), "--summary",
                    str(summary)], check=True, capture_output=True)
    review = subprocess.run([sys.executable, "-m", "canhil", "trace", "review", str(log), "--summary", str(summary),
                             "--json"], check=True, capture_output=True, text=True)
    proc, url, _ = _serving(["trace", "view", str(log), "--summary", str(summary), "--view-speed", "0"])
    try:
        _wait_final(url)
        final = _get(url + "api/summary")
        series = _get(url + "api/series?since=-1&delays_since=-1")
        state = _get(url + "api/state")
    finally:
        proc.terminate()
        proc.communicate(timeout=60)
    expected = json.loads(review.stdout)
    assert final == expected
    sensors = next(m for m in expected["messages"] if m["name"] == "VDM_Sensors")["count"]
    assert series["rows"]["count"] == sensors  # one row per sensor frame
    assert series["delays"]["count"] == expected["loop_delay_s"]["count"]  # the review's matched delays
    assert max(series["delays"]["columns"]["delay_s"]) == pytest.approx(expected["loop_delay_s"]["max"], abs=1e-6)
    assert state["meta"]["delay_bound_s"] == json.loads(summary.read_text())["loop_delay_budget"]["total_s"]
    assert [x for x in series["rows"]["columns"]["bus_load"] if x is not None]  # --summary gave the bit rate
