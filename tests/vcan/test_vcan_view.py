"""``canhil run --view`` on a real vcan0: the view the parent serves shows the vehicle process's loop, a control
posted to it starts an attack there, and the page's summary is the one the command writes.

A script polls the view's API inside the VM (its own loopback) as a browser would. As in test_vcan_canhil.py
the loop runs ten times slower than real time under software emulation.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from .guests import Guest
from .test_vcan_canhil import skip_if_the_host_stalled

SCRIPT = r"""
set -u
ip link set lo up  # the view listens on loopback, which the VM's init leaves down
"$PYTHON" -m canhil run --interface socketcan --channel vcan0 --bus ideal --scenario slc --duration 3 \
    --time-scale 10 --max-lateness 1 --view 0 --view-linger 600 --summary "$OUT/view.json" \
    > /dev/null 2> "$OUT/view.err" & r_pid=$!
"$PYTHON" "$OUT/client.py" "$OUT" > "$OUT/client.txt" 2>&1
echo "client=$?" > "$OUT/rc.txt"
kill -TERM "$r_pid" 2> /dev/null
wait "$r_pid"
echo "run=$?" >> "$OUT/rc.txt"
"""

CLIENT = r'''
import json, pathlib, re, sys, time, urllib.request

out = pathlib.Path(sys.argv[1])
err = out / "view.err"


def get(path):
    with urllib.request.urlopen(url + path, timeout=30) as r:
        return json.loads(r.read())


def post(body):
    req = urllib.request.Request(url + "api/control", data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json", "X-Canhil-Token": token})
    with urllib.request.urlopen(req, timeout=30) as r:
        return r.status


def rows():
    return get("api/series?since=-1")["rows"]["count"]


def wait(what, test, seconds):
    deadline = time.monotonic() + seconds
    while not test():
        if time.monotonic() > deadline:
            sys.exit(f"timed out waiting for {what}")
        time.sleep(0.2)


def address():
    m = re.search(r"with controls at (\S+)\?token=(\S+)", err.read_text() if err.exists() else "")
    return m and m.groups()


wait("the view's address", address, 600)
url, token = address()
wait("the loop's rows", lambda: rows() >= 30, 600)
assert post({"do": "attack", "kind": "injection", "on": True}) == 202
start = rows()
wait("half a second of the attack", lambda: rows() >= start + 50, 600)
assert post({"do": "attack", "kind": "injection", "on": False}) == 202
wait("the end of the run", lambda: get("api/state")["final"], 900)
(out / "api.json").write_text(json.dumps(get("api/summary")))
(out / "state.json").write_text(json.dumps(get("api/state")))
'''


def _prepare(out: Path) -> str:
    (out / "client.py").write_text(CLIENT)
    return SCRIPT


GUEST = Guest("vcan-view", _prepare, timeout_s=1200)


@pytest.fixture(scope="module")
def vm_view(vcan_guests) -> Path:
    return vcan_guests(GUEST)


@pytest.mark.vcan
@pytest.mark.slow
def test_canhil_run_with_a_view_shows_the_loop_and_an_attack_posted_to_it_runs_in_the_vehicle(vm_view: Path):
    rc = (vm_view / "rc.txt").read_text()
    if "run=0" not in rc or "client=0" not in rc:
        skip_if_the_host_stalled(vm_view / "view.err")
    client = (vm_view / "client.txt").read_text()
    assert "client=0" in rc, client + (vm_view / "view.err").read_text()
    assert "run=0" in rc, (vm_view / "view.err").read_text()
    written = json.loads((vm_view / "view.json").read_text())
    assert json.loads((vm_view / "api.json").read_text()) == written  # the page's summary is the command's
    state = json.loads((vm_view / "state.json").read_text())
    assert state["meta"]["command"] == "run" and state["meta"]["mode"] == "real-time"
    assert state["rows"] >= 100  # the vehicle process's 10 ms rows reached the parent's server
    assert [a["action"] for a in written["actions"]] == ["start attack", "stop attack"]
    start, stop = (a["t_s"] for a in written["actions"])
    assert written["attacks"] == [{"attack": f"injection:{start:g}-{stop:g}",
                                   "frames_sent": written["attacks"][0]["frames_sent"]}]
    assert written["attacks"][0]["frames_sent"] > 0
    assert written["processes"] == {"vehicle_exit": 0, "controller_exit": 0}
