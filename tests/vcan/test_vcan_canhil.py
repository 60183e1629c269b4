"""canhil's two ECUs as two OS processes on a real vcan0 (natively, or inside the QEMU harness).

One VM boot runs four scenarios: ``canhil run`` with ``candump -L vcan0`` beside it; the vehicle and the
controller started by hand and the controller killed with SIGKILL mid-run; ``canhil run`` interrupted with
SIGINT; and ``canhil run`` at a time scale the VM cannot follow, which must stop with the lateness error.
Under software emulation everything is slow, so the emulation runs ten times slower than real time
(``--time-scale 10``), and the first three scenarios, which check function and not timing, let events run a
second of emulated time late (``--max-lateness 1``, 10 s of wall time): the emulator stalls for seconds now
and then when the host is busy. When it stalled even longer, those tests skip with the lateness it saw.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from canhil.codec.messages import Contract
from canhil.trace.reader import LogReader

from .guests import Guest

SCRIPT = r"""
set -u
candump -L vcan0 > "$OUT/candump.log" & cd_pid=$!
for i in $(seq 100); do grep -q 'vcan0 .* raw' /proc/net/can/rcvlist_all && break; sleep 0.1; done
"$PYTHON" -m canhil run --interface socketcan --channel vcan0 --bus loaded --scenario slc --duration 2 --time-scale 10 \
    --max-lateness 1 --trace "$OUT/run.log" --summary "$OUT/run.json" > "$OUT/run.txt" 2> "$OUT/run.err"
echo "run=$?" > "$OUT/rc.txt"
kill "$cd_pid"; wait "$cd_pid"

"$PYTHON" -m canhil controller --interface socketcan --channel vcan0 --law hinf --time-scale 10 --max-lateness 1 \
    --ready-file "$OUT/c.ready" --summary "$OUT/c.json" > /dev/null 2> "$OUT/c.err" & c_pid=$!
for i in $(seq 600); do test -e "$OUT/c.ready" && break; sleep 0.1; done
"$PYTHON" -m canhil vehicle --interface socketcan --channel vcan0 --bus ideal --scenario slc --duration 2 \
    --time-scale 10 --max-lateness 1 --ready-file "$OUT/v.ready" --trace "$OUT/kill.log" --summary "$OUT/v.json" \
    > /dev/null 2> "$OUT/v.err" & v_pid=$!
for i in $(seq 600); do test -e "$OUT/v.ready" && break; sleep 0.1; done
sleep 8
kill -9 "$c_pid"
wait "$v_pid"
echo "vehicle=$?" >> "$OUT/rc.txt"

"$PYTHON" -m canhil run --interface socketcan --channel vcan0 --bus ideal --scenario dlc --time-scale 10 \
    --max-lateness 1 --trace "$OUT/int.log" --summary "$OUT/int.json" > /dev/null 2> "$OUT/int.err" & r_pid=$!
for i in $(seq 1500); do
    test -s "$OUT/int.log" && test "$(wc -l < "$OUT/int.log")" -gt 300 && break
    kill -0 "$r_pid" 2> /dev/null || break  # it ended on its own (an error): nothing to interrupt
    sleep 0.2
done
kill -INT "$r_pid" 2> /dev/null
wait "$r_pid"
echo "interrupted=$?" >> "$OUT/rc.txt"

t0=$(date +%s)
"$PYTHON" -m canhil run --interface socketcan --channel vcan0 --bus loaded --scenario slc --duration 6 \
    --time-scale 0.2 > /dev/null 2> "$OUT/fast.err"
echo "fast=$? seconds=$(( $(date +%s) - t0 ))" >> "$OUT/rc.txt"
"""


GUEST = Guest("vcan-canhil", lambda out: SCRIPT, timeout_s=900)  # four scenarios, each slow under emulation


@pytest.fixture(scope="module")
def vm_run(vcan_guests) -> Path:
    return vcan_guests(GUEST)


def skip_if_the_host_stalled(*errs: Path) -> None:
    """A stall of the emulator beyond the lateness bound stops the ECU: the host, not canhil, decided that."""
    for err in errs:
        text = err.read_text() if err.exists() else ""
        stalled = [line for line in text.splitlines() if "real time fell behind" in line]
        if stalled:
            pytest.skip(f"the emulated host stalled beyond the lateness bound: {stalled[0]}")


def frames_by_name(path: Path) -> dict[str, int]:
    contract = Contract.load()
    counts: dict[str, int] = {}
    for f in LogReader(path):
        codec = contract.by_id(f.can_id, f.extended)
        if codec is not None:
            codec.decode(f.data)  # raises on a bad length or CRC
            counts[codec.name] = counts.get(codec.name, 0) + 1
    return counts


@pytest.mark.vcan
@pytest.mark.slow
def test_canhil_run_two_processes_over_vcan0_and_candump_sees_both_ecus(vm_run: Path) -> None:
    rc = (vm_run / "rc.txt").read_text()
    if "run=0" not in rc:
        skip_if_the_host_stalled(vm_run / "run.err")
    assert "run=0" in rc, (vm_run / "run.err").read_text()
    summary = json.loads((vm_run / "run.json").read_text())
    assert summary["processes"] == {"vehicle_exit": 0, "controller_exit": 0}
    late = max(summary["lateness_s"]["max_s"], summary["controller"]["lateness_s"]["max_s"])
    if late <= 0.05:  # within the command timeout: nearly every command of the 2 s came back and steered
        assert summary["loop_delay_s"]["count"] > 100
    else:  # a stalled emulator made commands stale on arrival; what is promised is that they came back
        print(f"the emulated host ran an ECU up to {1e3 * late:.0f} ms late: "
              f"{summary['loop_delay_s']['count']} commands steered the car")
        assert summary["loop_delay_s"]["count"] > 0
    assert summary["frames"]["LCC_Command"] > 100
    seen = frames_by_name(vm_run / "candump.log")  # what the kernel's vcan0 carried, decoded with the DBC
    assert seen.get("VDM_Sensors", 0) >= 150 and seen.get("VDM_Chassis", 0) >= 150
    assert seen.get("LCC_Command", 0) >= 150
    assert sum(1 for _ in LogReader(vm_run / "candump.log")) > sum(seen.values())  # the restbus too


@pytest.mark.vcan
@pytest.mark.slow
def test_sigkill_of_the_controller_leaves_the_vehicle_running_in_fallback(vm_run: Path) -> None:
    if "vehicle=0" not in (vm_run / "rc.txt").read_text():
        skip_if_the_host_stalled(vm_run / "v.err")
    assert "vehicle=0" in (vm_run / "rc.txt").read_text(), (vm_run / "v.err").read_text()
    v = json.loads((vm_run / "v.json").read_text())
    late = v["lateness_s"]["max_s"]
    if late > 0.05:  # beyond the command timeout: the timing below is the host's, not canhil's
        pytest.skip(f"the emulated host ran the vehicle ECU up to {1e3 * late:.0f} ms late")
    assert v["fallback_events"]["vehicle"] >= 1
    assert v["duration_s"] == pytest.approx(2.0, abs=0.05)  # it ran its scenario to the end
    logged = frames_by_name(vm_run / "kill.log")
    assert logged == v["frames"]  # every frame on the emulated wire is in the trace


@pytest.mark.vcan
@pytest.mark.slow
def test_sigint_to_canhil_run_stops_both_ecus_with_trace_and_summary_complete(vm_run: Path) -> None:
    if "interrupted=130" not in (vm_run / "rc.txt").read_text():
        skip_if_the_host_stalled(vm_run / "int.err")
    assert "interrupted=130" in (vm_run / "rc.txt").read_text(), (vm_run / "int.err").read_text()
    s = json.loads((vm_run / "int.json").read_text())
    assert s["processes"] == {"vehicle_exit": 0, "controller_exit": 0}
    assert 0.2 < s["duration_s"] < 9.0  # stopped mid-scenario (the double lane change lasts 10 s)
    assert frames_by_name(vm_run / "int.log") == s["frames"]  # the trace is complete up to the last frame


@pytest.mark.vcan
@pytest.mark.slow
def test_a_time_scale_the_host_cannot_follow_ends_with_the_lateness_error(vm_run: Path) -> None:
    """Five times faster than real time under software emulation: stopped early, not run for minutes."""
    rc = dict(item.split("=") for item in (vm_run / "rc.txt").read_text().split() if item.startswith(("fast", "sec")))
    err = (vm_run / "fast.err").read_text()
    assert rc["fast"] == "1" and "Traceback" not in err, err
    assert "real time fell behind" in err and "--time-scale 0.2" in err
    # not the twelve minutes it once ran: the start-up of two Pythons under emulation (142 s on a busy host),
    # then a prompt stop
    assert int(rc["seconds"]) < 300
