"""An attacker as a third OS process on a real vcan0: ``canhil run --attack`` with E2E only and with SecOC.

One VM boot, two short runs (2.5 s of vehicle time, ten times slower than real time, a seeded injection from
0.5 s to 1.5 s after the loop starts). vcan0 gets the CAN FD MTU for the secured command. What is asserted is
the security outcome, which does not depend on how late the emulated host ran the events (their lateness is
reported, and a run it stopped is skipped with it): with E2E only the other process's forged commands are used
by the vehicle and the review of the recorded trace flags them; with SecOC every one of its frames is rejected,
by kind, and none is used.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from .guests import Guest
from .test_vcan_canhil import skip_if_the_host_stalled

KEY_HEX = "2b7e151628aed2a6abf7158809cf4f3c"
ATTACK = "injection:0.5-1.5:steer=0.03,seed=7"

SCRIPT = r"""
set -u
ip link set vcan0 down && ip link set vcan0 mtu 72 && ip link set vcan0 up || exit 3
run() {
    name=$1; shift
    "$PYTHON" -m canhil run --interface socketcan --channel vcan0 --bus ideal --scenario slc --duration 2.5 \
        --time-scale 10 --max-lateness 1 --attack "$ATTACK" --trace "$OUT/$name.log" --summary "$OUT/$name.json" \
        "$@" > "$OUT/$name.txt" 2> "$OUT/$name.err"
    echo "$name=$?" >> "$OUT/rc.txt"
}
run e2e
run secoc --secoc "$OUT/keys.toml"
"""


def _prepare(out: Path) -> str:
    (out / "keys.toml").write_text(f'LCC_Command = "{KEY_HEX}"\n')
    (out / "keys.toml").chmod(0o600)  # a private key file, as a user keeps one (else each process warns)
    return f"ATTACK='{ATTACK}'\n" + SCRIPT


GUEST = Guest("vcan-attack", _prepare, timeout_s=600)  # six Pythons start under emulation


@pytest.fixture(scope="module")
def vm_run(vcan_guests) -> Path:
    return vcan_guests(GUEST)


def _summary(out: Path, name: str) -> dict:
    if f"{name}=0" not in (out / "rc.txt").read_text():
        skip_if_the_host_stalled(out / f"{name}.err")
    assert f"{name}=0" in (out / "rc.txt").read_text(), (out / f"{name}.err").read_text()
    s = json.loads((out / f"{name}.json").read_text())
    assert s["processes"] == {"vehicle_exit": 0, "controller_exit": 0, "attacker_exits": [0]}
    assert s["lateness_s"]["count"] > 0  # how late the host ran it is reported, not assumed
    (attack,) = s["attacks"]
    assert attack["attack"] == "injection:0.5-1.5" and attack["loop_seen_at_s"] is not None
    assert attack["frames_sent"] > 20
    return s


@pytest.mark.vcan
@pytest.mark.slow
def test_with_e2e_only_the_attacker_process_steers_the_car_and_review_flags_it(vm_run: Path) -> None:
    s = _summary(vm_run, "e2e")
    used = s["commands_used_by_sender"]
    assert used["ATK"] > 0 and used["LCC"] > 0 and used["ATK"] + used["LCC"] == s["commands_applied"]
    secured = _summary(vm_run, "secoc")
    assert s["peak_yaw_error_deg_s"] > secured["peak_yaw_error_deg_s"]  # what the forged steering caused
    text = (vm_run / "e2e.txt").read_text()
    assert "attack injection:0.5-1.5:" in text and "'ATK': " in text
    review = subprocess.run([sys.executable, "-m", "canhil", "trace", "review", str(vm_run / "e2e.log"), "--json"],
                            capture_output=True, text=True, timeout=300)
    assert review.returncode == 0, review.stderr
    ids = json.loads(review.stdout)["intrusion"]
    assert ids["too_fast"].get("LCC_Command", 0) > 0  # a second sender between the controller's frames
    assert ids["counter"].get("LCC_Command")


@pytest.mark.vcan
@pytest.mark.slow
def test_with_secoc_every_frame_of_the_attacker_process_is_rejected_and_none_used(vm_run: Path) -> None:
    s = _summary(vm_run, "secoc")
    sent = s["attacks"][0]["frames_sent"]
    assert s["commands_used_by_sender"] == {"LCC": s["commands_applied"], "ATK": 0}
    assert s["commands_applied"] > 100  # the controller's secured commands still steer the car
    rejected = s["secoc"]["rejected"]
    assert sum(rejected.values()) == sent, rejected  # every forged frame reached the vehicle and was rejected
    assert KEY_HEX not in (vm_run / "secoc.txt").read_text() + (vm_run / "secoc.json").read_text()
