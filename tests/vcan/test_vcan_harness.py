"""The vcan harness: a real two-process python-can exchange over vcan0 with candump beside it, plus the
plumbing the later scenario tests rely on (exit code, output, environment, out_dir, timeouts)."""

from __future__ import annotations

import json
import lzma
import time
from pathlib import Path

import pytest

from .can_peer import PING_ID, PONG_ID, payload
from .harness import REPO_ROOT, VmError, _copy_module, run_native

PEER = Path(__file__).with_name("can_peer.py").relative_to(REPO_ROOT)
FRAMES = 200

# Runs inside the VM. Each wait is bounded so a broken step ends with its own exit code, not a hang.
TWO_PROCESS_SCRIPT = f"""set -u
wait_for() {{  # wait_for <tenths of a second> <description> <test...>
    n=$1; what=$2; shift 2
    until "$@"; do
        n=$((n - 1)); [ "$n" -gt 0 ] || {{ echo "gave up waiting for $what" >&2; exit 90; }}
        sleep 0.1
    done
}}
candump -L vcan0 > "$OUT/candump.log" 2> "$OUT/candump.err" &
candump_pid=$!
# candump listens once its raw socket is in the kernel's receive list for vcan0.
wait_for 100 candump grep -q 'vcan0 .* raw' /proc/net/can/rcvlist_all
# the echo's wait for a frame covers the sender's start: a Python under emulation, beside other guests
"$PYTHON" {PEER} echo --count {FRAMES} --ready "$OUT/echo.ready" --timeout 240 > "$OUT/echo.json" &
echo_pid=$!
wait_for 900 "the echo process" test -e "$OUT/echo.ready"
"$PYTHON" {PEER} send --count {FRAMES} > "$OUT/send.json" || exit 91
wait "$echo_pid" || exit 92
kill "$candump_pid"
wait "$candump_pid"
echo done
"""


def candump_frames(path: Path) -> list[tuple[float, str, int, bytes]]:
    """Parse ``candump -L`` lines: ``(1700000000.123456) vcan0 100#0102``."""
    frames = []
    for line in path.read_text().splitlines():
        stamp, channel, frame = line.split()
        can_id, _, data = frame.partition("#")
        frames.append((float(stamp.strip("()")), channel, int(can_id, 16), bytes.fromhex(data)))
    return frames


@pytest.mark.vcan
@pytest.mark.slow
def test_two_processes_exchange_frames_over_vcan0_and_candump_sees_both(vcan_vm, tmp_path: Path) -> None:
    result = vcan_vm(TWO_PROCESS_SCRIPT, timeout_s=300, out_dir=tmp_path)
    assert result.rc == 0, f"rc {result.rc}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}"

    expected = [payload(i) for i in range(FRAMES)]
    sent = json.loads((tmp_path / "send.json").read_text())
    echoed = json.loads((tmp_path / "echo.json").read_text())
    assert echoed["received"] == [p.hex() for p in expected]
    assert sent["pongs"] == [p.hex() for p in expected]

    frames = candump_frames(tmp_path / "candump.log")
    assert {channel for _, channel, _, _ in frames} == {"vcan0"}
    # Ping-pong: every ping is followed by its own pong, so both directions alternate on the wire.
    wire = [(can_id, data) for _, _, can_id, data in frames]
    assert wire == [frame for p in expected for frame in ((PING_ID, p), (PONG_ID, p))]
    stamps = [stamp for stamp, _, _, _ in frames]
    assert stamps == sorted(stamps)
    print(
        f"vcan0 two-process: {len(frames)} frames, VM {result.elapsed_s:.1f} s (boot {result.boot_s:.1f} s), "
        f"round trip median {sent['rtt_ms_median']:.2f} ms, p99 {sent['rtt_ms_p99']:.2f} ms"
    )


PLUMBING_SCRIPT = """echo "cwd=$(pwd)"
echo "to stderr" >&2
ip -details link show vcan0 > "$OUT/link.txt"
printf '%s' "$QUOTED" > "$OUT/env.txt"
touch /tmp/probe && touch "$HOME/probe" && echo "tmp and home writable"
touch vcan-harness-probe && echo "root writable in RAM"
test "$PYTHONDONTWRITEBYTECODE" = 1 && echo "no bytecode writes"
test "$(command -v python)" = "$(dirname "$PYTHON")/python" && echo "python is the test run's"
sleep 600 > /dev/null &
exit 7
"""


@pytest.mark.vcan
@pytest.mark.slow
def test_script_exit_code_output_environment_and_out_dir_come_back(vcan_vm, tmp_path: Path) -> None:
    quoted = "it's \"quoted\" $HOME `x` \\ ;"
    start = time.monotonic()
    result = vcan_vm(PLUMBING_SCRIPT, timeout_s=120, out_dir=tmp_path, env={"QUOTED": quoted})
    assert result.rc == 7
    assert f"cwd={REPO_ROOT}" in result.stdout
    assert "to stderr" in result.stderr and "to stderr" not in result.stdout
    assert result.stdout.splitlines()[1:] == [
        "tmp and home writable", "root writable in RAM", "no bytecode writes", "python is the test run's",
    ]
    assert (tmp_path / "env.txt").read_text() == quoted
    assert "vcan" in (tmp_path / "link.txt").read_text()
    # The host root is shared read-only: the VM's writes stay in its RAM.
    assert not (REPO_ROOT / "vcan-harness-probe").exists()
    # The background sleep does not hold the run up: the power-off ends it.
    assert time.monotonic() - start < 100


@pytest.mark.vcan
def test_a_vm_that_cannot_boot_in_time_is_killed_with_the_console_tail(vcan_vm, tmp_path: Path) -> None:
    start = time.monotonic()
    with pytest.raises(VmError, match=r"did not come up within 0\.5 s.*console tail"):
        vcan_vm("true", timeout_s=0.5, out_dir=tmp_path)
    assert time.monotonic() - start < 10


def test_native_run_reports_rc_and_output_and_ends_background_jobs(tmp_path: Path) -> None:
    script = 'echo out; echo err >&2; sleep 600 & echo $! > "$OUT/bg.pid"; exit 4'
    result = run_native(script, timeout_s=30, out_dir=tmp_path)
    assert (result.rc, result.stdout, result.stderr) == (4, "out\n", "err\n")
    assert result.elapsed_s < 25
    stat = Path(f"/proc/{(tmp_path / 'bg.pid').read_text().strip()}/stat")
    deadline = time.monotonic() + 5
    while stat.exists() and time.monotonic() < deadline:  # SIGKILL is delivered, death takes a moment
        time.sleep(0.05)
    assert not stat.exists(), "the background job outlived the script"


def test_native_run_that_overruns_is_killed_with_a_clear_error(tmp_path: Path) -> None:
    start = time.monotonic()
    with pytest.raises(VmError, match=r"did not finish within 0\.5 s(.|\n)*started"):
        run_native("echo started; sleep 600", timeout_s=0.5, out_dir=tmp_path)
    assert time.monotonic() - start < 10


def test_compressed_modules_go_into_the_initramfs_uncompressed(tmp_path: Path) -> None:
    module = b"\x7fELF fake module body"
    (tmp_path / "vcan.ko.xz").write_bytes(lzma.compress(module))
    (tmp_path / "can.ko").write_bytes(module)
    dest = tmp_path / "initramfs"
    dest.mkdir()
    assert _copy_module(tmp_path / "vcan.ko.xz", dest) == "vcan.ko"
    assert _copy_module(tmp_path / "can.ko", dest) == "can.ko"
    assert (dest / "vcan.ko").read_bytes() == (dest / "can.ko").read_bytes() == module
