"""``examples/c-controller``: a controller in C written from ``docs/protocol.md`` alone, checked on this host.

It is built with the host's C compiler, warnings as errors. Its CRC is compared with canhil's on many payloads;
then a closed-loop trace of ``canhil sim`` is played into it (``--offline``: candump lines in, its commands out,
no socket), and every command it makes is decoded with cantools, checked with canhil's E2E receiver and
compared, number for number, with canhil's own PI law and force loop fed the same data. Faulty sensor frames
must be rejected by kind and stale data must make it say FALLBACK. On vcan0 the same program closes the loop
with ``canhil vehicle`` (``tests/vcan/test_vcan_c_controller.py``).
"""

from __future__ import annotations

import json
import random
import shutil
import subprocess
from pathlib import Path

import cantools
import pytest

from canhil.cli import main
from canhil.codec import e2e
from canhil.codec.dbc import default_dbc_path
from canhil.codec.messages import Contract
from canhil.control.inner import PiForceLoop
from canhil.control.law import PiLaw, default_controller_path, load_controller
from canhil.vehicle.manoeuvres import yaw_rate_reference
from canhil.vehicle.params import VehicleParams

SOURCE = Path(__file__).resolve().parents[1] / "examples" / "c-controller" / "lcc.c"
# the program's own constants (docs/protocol.md, "Numbers"): canhil's law is run with these, not the file's digits
K_R, K_I, CF, DELTA_MAX = -25945.0, -4356.0, 36261.0, 0.35


@pytest.fixture(scope="module")
def lcc(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler (cc, gcc or clang) on this host: the C controller cannot be built")
    exe = tmp_path_factory.mktemp("lcc") / "lcc"
    build = subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(SOURCE), "-lm"],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    return exe


def offline(lcc: Path, lines: list[str]) -> tuple[list[tuple[float, bytes]], dict]:
    """Play candump lines into the program; its commands (time, payload) and its closing summary."""
    out = subprocess.run([str(lcc), "--offline"], input="\n".join(lines) + "\n", capture_output=True, text=True,
                         check=True).stdout.splitlines()
    commands = []
    for line in out[:-1]:
        stamp, _, frame = line.split()
        can_id, data = frame.split("#")
        assert can_id == "1A1"
        commands.append((float(stamp.strip("()")), bytes.fromhex(data)))
    return commands, json.loads(out[-1])


@pytest.fixture(scope="module")
def closed_loop(tmp_path_factory) -> list[str]:
    """The VDM frames of a closed-loop single lane change on the ideal bus (the commands left out)."""
    trace = tmp_path_factory.mktemp("trace") / "slc.log"
    assert main(["sim", "--bus", "ideal", "--scenario", "slc", "--trace", str(trace)]) == 0
    return [line for line in trace.read_text().splitlines() if " 1A0#" in line or " 1A2#" in line]


def test_it_builds_without_warnings_and_passes_its_selftest(lcc):
    run = subprocess.run([str(lcc), "--selftest"], capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.strip() == "selftest: ok", run.stderr


def test_its_crc_is_canhils(lcc):
    rng = random.Random(24)
    for data_id in (2833, 3105, 2834, 0, 0xFFFF):
        for _ in range(20):
            payload = bytes(rng.randrange(256) for _ in range(8))
            out = subprocess.run([str(lcc), "--crc", str(data_id), payload.hex()], capture_output=True, text=True,
                                 check=True).stdout
            assert int(out, 16) == e2e.p1_crc(data_id, payload[1:]), (data_id, payload.hex())


def test_bad_arguments_are_one_line_and_non_zero(lcc):
    for argv in (["--crc", "70000", "00" * 8], ["--crc", "3105", "abc"], ["-s", "0"], ["--nonsense"]):
        run = subprocess.run([str(lcc), *argv], capture_output=True, text=True)
        assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, (argv, run.stderr)


def test_its_commands_are_valid_frames_and_the_law_is_canhils(lcc, closed_loop):
    commands, summary = offline(lcc, closed_loop)
    db = cantools.database.load_file(default_dbc_path())
    contract = Contract.load()
    receiver = contract.command.receiver()
    hinf = load_controller(default_controller_path("hinf"))
    law = PiLaw(hinf.replace(K=(0.0, K_R, K_I)))
    inner = PiForceLoop(0.1 / CF, 12.0 / CF, cf_front=CF, delta_max=DELTA_MAX)
    params = VehicleParams.from_dict(hinf.vehicle)

    expected = []  # (time, echo, FyfDemand, SteerAngleCmd, status) as canhil computes them from the same data
    sensors = chassis = 0
    fyf_actual = None
    for line in closed_loop:
        stamp, _, frame = line.split()
        can_id, data = frame.split("#")
        values = db.decode_message(int(can_id, 16), bytes.fromhex(data))
        if can_id == "1A2":
            chassis += 1
            if chassis >= 2:  # the receiver is VALID from its second frame on
                fyf_actual = values["FyfActual"]
            continue
        sensors += 1
        if sensors == 1:
            continue  # the first frame only starts the counter sequence
        vx = max(values["VehSpeed"], 1.0)
        step = law.update(values["YawRate"], yaw_rate_reference(values["SteerWheelReq"], vx, params), None, 0.01)
        delta = inner.update(step.fyf_demand, fyf_actual, values["YawRate"], None, vx, 0.01)
        expected.append((float(stamp.strip("()")), values["SampleTime"], step.fyf_demand, delta,
                         "SATURATED" if step.saturated else "ACTIVE"))

    assert commands[0][0] < 0.001 and db.decode_message(0x1A1, commands[0][1])["CtrlStatus"] == "INIT"
    answers = commands[1:]
    assert len(answers) == len(expected) == 599
    assert summary["commands"]["ACTIVE"] + summary["commands"]["SATURATED"] == 599
    assert summary["rejected"] == {"VDM_Sensors": {}, "VDM_Chassis": {}}
    for k, ((t, data), (t_ref, echo, fyf, delta, status)) in enumerate(zip(answers, expected)):
        assert t == pytest.approx(t_ref, abs=1e-6)
        assert receiver.check(data, round(t * 1e9)).usable and contract.command.decode(data)  # CRC, counter
        assert data[1] & 0x0F == (k + 1) % 15
        got = db.decode_message(0x1A1, data)
        assert got["EchoSampleTime"] == echo and got["CtrlStatus"] == status
        assert got["FyfDemand"] == pytest.approx(fyf, abs=0.1)
        assert got["SteerAngleCmd"] == pytest.approx(delta, abs=1e-5)
    assert max(abs(f) for _, _, f, _, _ in expected) > 100  # the manoeuvre really asks the law for something


def test_faulty_sensor_frames_are_rejected_by_kind_and_never_answered(lcc, closed_loop):
    lines = list(closed_loop)
    sensor_rows = [i for i, line in enumerate(lines) if " 1A0#" in line]

    def tamper(row: int, change) -> float:
        stamp, channel, frame = lines[row].split()
        can_id, data = frame.split("#")
        lines[row] = f"{stamp} {channel} {can_id}#{change(bytes.fromhex(data)).hex().upper()}"
        return float(stamp.strip("()"))

    bad_crc = tamper(sensor_rows[100], lambda d: bytes([d[0] ^ 0x10]) + d[1:])
    short = tamper(sensor_rows[200], lambda d: d[:7])
    repeated_row = sensor_rows[300]
    lines[repeated_row] = lines[repeated_row].split()[0] + " vcan0 " + lines[sensor_rows[299]].split()[2]
    repeated = float(lines[repeated_row].split()[0].strip("()"))
    commands, summary = offline(lcc, lines)
    answered = {round(t, 6) for t, _ in commands}
    for t in (bad_crc, short, repeated):
        assert round(t, 6) not in answered
    kinds = summary["rejected"]["VDM_Sensors"]
    # each rejected frame leaves a counter gap of 2 before the next one: OK_SOME_LOST, used
    assert kinds == {"WRONG_CRC": 1, "WRONG_LENGTH": 1, "REPEATED": 1, "OK_SOME_LOST": 3}
    assert summary["rejected"]["VDM_Chassis"] == {}


def test_after_the_data_timeout_it_says_fallback_and_comes_back(lcc, closed_loop):
    gap = [line for line in closed_loop if not 2.0 <= float(line.split()[0].strip("()")) < 2.1]
    commands, summary = offline(lcc, gap)
    db = cantools.database.load_file(default_dbc_path())
    status = [(t, db.decode_message(0x1A1, d)["CtrlStatus"]) for t, d in commands]
    fallback = [t for t, s in status if s == "FALLBACK"]
    assert fallback and min(fallback) > 1.99 + 0.03  # not before the last data are 30 ms old
    assert summary["commands"]["FALLBACK"] >= 1 and summary["rejected"]["VDM_Sensors"]["NO_NEW_DATA"] == 1
    assert status[-1][1] == "ACTIVE"  # the sequence restarted and the law runs again
