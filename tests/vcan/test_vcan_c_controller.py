"""A foreign ECU on the wire: the C controller of ``examples/c-controller`` against ``canhil vehicle --bus wire`` on a
real vcan0 (natively, or inside the QEMU harness), and ``canhil run --bus wire``. The program is built inside the
guest with the host's compiler (into the guest's RAM: its root is read-only underneath), knows nothing of canhil but
``docs/protocol.md``, and answers every sensor frame. The vehicle runs the first 3 s of the single lane change (the
steering, 1 to 3 s) twenty times slower than real time (the guest is slow, and the host it shares is often busy: at
ten times a stall of the guest was seen to outlast the command timeout), and reports what the foreign ECU did:
commands applied, E2E faults by kind, the tracking of its PI law, the loop delay from the kernel's receive
timestamps. ``candump`` beside them shows what vcan0 really carried.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from .guests import Guest
from .test_vcan_canhil import frames_by_name, skip_if_the_host_stalled

# The C program runs the packaged H∞ law's gains with eq. (49); canhil sim measures that law at 1.011 deg/s over
# the first 3 s of this manoeuvre (1.025 over all 6 s), and on vcan0 in the QEMU guest the vehicle measured the C
# program at 1.025 deg/s too over all 6 s in two runs (599 of 601 samples answered and applied, loop delay median
# 0.7 and 1.0 ms). The bound leaves room for a guest that ran late, not for a law that does not track.
RMS_BOUND_DEG_S = 1.2
STALL_BOUND_S = 0.04  # a command handled this late still comes within the 50 ms command timeout

SCRIPT = r"""
set -u
build=$(mktemp -d)
cc -std=c11 -O2 -Wall -Wextra -Werror -o "$build/lcc" "$REPO/examples/c-controller/lcc.c" -lm 2> "$OUT/cc.err"
echo "cc=$?" > "$OUT/rc.txt"
candump -L vcan0 > "$OUT/candump.log" & cd_pid=$!
"$build/lcc" -i vcan0 -s 20 > "$OUT/lcc.json" 2> "$OUT/lcc.err" & lcc_pid=$!
for i in $(seq 100); do test "$(grep -c 'vcan0 .* raw' /proc/net/can/rcvlist_all)" -ge 3 && break; sleep 0.1; done
"$PYTHON" -m canhil vehicle --interface socketcan --channel vcan0 --bus wire --scenario slc --duration 3 \
    --time-scale 20 --max-lateness 1 --law hinf --trace "$OUT/wire.log" --summary "$OUT/wire.json" \
    > "$OUT/wire.txt" 2> "$OUT/wire.err"
echo "vehicle=$?" >> "$OUT/rc.txt"
kill "$lcc_pid"; wait "$lcc_pid"
echo "lcc=$?" >> "$OUT/rc.txt"
kill "$cd_pid"; wait "$cd_pid"

"$PYTHON" -m canhil run --interface socketcan --channel vcan0 --bus wire --scenario slc --duration 1.5 --time-scale 10 \
    --max-lateness 1 --junit "$OUT/run.xml" --summary "$OUT/run.json" > "$OUT/run.txt" 2> "$OUT/run.err"
echo "run=$?" >> "$OUT/rc.txt"
"""


GUEST = Guest("vcan-c", lambda out: SCRIPT, timeout_s=900)  # a compile and four Pythons under emulation


@pytest.fixture(scope="module")
def vm_run(vcan_guests) -> Path:
    return vcan_guests(GUEST)


def _rc(out: Path) -> str:
    return (out / "rc.txt").read_text()


@pytest.mark.vcan
@pytest.mark.slow
def test_the_c_controller_closes_the_loop_with_the_vehicle_on_the_wire(vm_run: Path) -> None:
    assert "cc=0" in _rc(vm_run), (vm_run / "cc.err").read_text()
    if "vehicle=0" not in _rc(vm_run):
        skip_if_the_host_stalled(vm_run / "wire.err")
    assert "vehicle=0" in _rc(vm_run), (vm_run / "wire.err").read_text()
    s = json.loads((vm_run / "wire.json").read_text())
    print(f"C controller on vcan0: {s['commands_applied']} commands applied of {s['frames']['VDM_Sensors']} "
          f"samples, RMS yaw error {s['rms_yaw_error_deg_s']:.3f} deg/s, loop delay median "
          f"{1e3 * s['loop_delay_s']['median_s']:.2f} ms, handled after receipt median "
          f"{1e3 * s['apply_lateness_s']['median_s']:.2f} ms; "
          f"vehicle late up to {1e3 * s['lateness_s']['max_s']:.0f} ms")
    assert s["bus_timing"] == "wire"
    assert s["e2e_errors"] == {}
    assert s["unstamped_commands"] == 0  # SocketCAN's receive timestamps are on the host's clock
    assert s["commands_over_limit"] == 0 and s["u_max_n"] == 1125.0  # it clamps to the limit it was told
    text = (vm_run / "wire.txt").read_text()
    assert "bus wire: the wire's own timing, no emulation" in text and "commands applied" in text
    assert frames_by_name(vm_run / "wire.log") == s["frames"]  # the trace holds what the summary counted
    # The loop is the host's as much as the programs': a guest stalled beyond this bound can hold commands past
    # the vehicle's command timeout, which then gives the steering back to the driver. Only then, and only if
    # the figures below show it, the host and not the controller is to blame.
    stalled = max(s["lateness_s"]["max_s"], s["apply_lateness_s"]["max_s"], s["loop_delay_s"]["max_s"])
    off = (s["fallback_events"]["vehicle"] or s["commands_applied"] <= 0.9 * s["frames"]["VDM_Sensors"]
           or s["rms_yaw_error_deg_s"] >= RMS_BOUND_DEG_S)
    if stalled > STALL_BOUND_S and off:
        pytest.skip(f"the emulated host held the loop up to {1e3 * stalled:.0f} ms (vehicle events, handling or "
                    f"the C program), beyond {1e3 * STALL_BOUND_S:.0f} ms: {s['commands_applied']} commands "
                    f"applied, RMS {s['rms_yaw_error_deg_s']:.3f} deg/s are the host's")
    assert s["commands_applied"] > 0.9 * s["frames"]["VDM_Sensors"]
    assert s["loop_delay_s"]["count"] > 0.9 * s["frames"]["VDM_Sensors"]
    assert s["fallback_events"] == {"vehicle": 0}
    assert s["rms_yaw_error_deg_s"] < RMS_BOUND_DEG_S


@pytest.mark.vcan
@pytest.mark.slow
def test_the_c_controller_sent_valid_frames_on_vcan0_and_rejected_none(vm_run: Path) -> None:
    assert "lcc=0" in _rc(vm_run), (vm_run / "lcc.err").read_text()
    summary = json.loads((vm_run / "lcc.json").read_text().strip().splitlines()[-1])
    faults = {kind for kinds in summary["rejected"].values() for kind in kinds if kind.startswith("WRONG")}
    assert not faults, summary  # the vehicle's frames were right
    assert summary["commands"]["ACTIVE"] + summary["commands"]["SATURATED"] > 250  # of 300 samples
    seen = frames_by_name(vm_run / "candump.log")  # decoded with canhil's codec: a bad CRC or length raises
    assert seen["LCC_Command"] >= summary["commands"]["ACTIVE"] and seen["VDM_Sensors"] > 250


@pytest.mark.vcan
@pytest.mark.slow
def test_canhil_run_on_the_wire(vm_run: Path) -> None:
    # 0: the verdict passed, 3: a check failed (the run itself went through either way)
    if "run=0" not in _rc(vm_run) and "run=3" not in _rc(vm_run):
        skip_if_the_host_stalled(vm_run / "run.err")
    assert "run=0" in _rc(vm_run) or "run=3" in _rc(vm_run), (vm_run / "run.err").read_text()
    s = json.loads((vm_run / "run.json").read_text())
    checks = {c["name"]: c for c in s["verdict"]["checks"]}
    assert checks["loop_delay_bound"]["status"] == "skipped"  # the wire's own timing has no analytical bound
    assert "canhil run slc wire" in (vm_run / "run.xml").read_text()
    assert s["bus_timing"] == "wire" and s["processes"] == {"vehicle_exit": 0, "controller_exit": 0}
    assert s["commands_applied"] > 50 and s["e2e_errors"]["received_by_vehicle"] == {}
    assert s["loop_delay_s"]["count"] > 50 and s["unstamped_commands"] == 0
