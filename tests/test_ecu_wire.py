"""The vehicle ECU facing a foreign controller: every E2E fault of its commands is reported by kind, on the
emulated bus and on the wire; and on the wire (``--bus wire``) the loop delay ends at the receive timestamp.

The foreign controller here is written from ``docs/protocol.md`` alone: it reads VDM_Sensors bit by bit, builds
LCC_Command bit by bit and computes its CRC with its own bitwise CRC-8, so the vehicle's checks are tested
against an independent sender, not against canhil's own encoder.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest

from canhil.bus.frame import Frame
from canhil.bus.presets import get_preset
from canhil.cli import main
from canhil.cli._ecu_args import summary_text
from canhil.clock import RealTimeClock, VirtualClock, ns
from canhil.codec.dbc import load_database
from canhil.codec.messages import Contract
from canhil.ecu.realtime_runner import run_realtime
from canhil.ecu.runner import VehicleSpec, make_vehicle
from canhil.errors import LatenessError
from canhil.vehicle.manoeuvres import get_manoeuvre

MS = 1_000_000
SENSORS_ID, COMMAND_ID = 0x1A0, 0x1A1
COMMAND_DATA_ID = 3105  # LCC_Command's E2E_DataID


def crc8_p1(data: bytes) -> int:
    """CRC-8, polynomial 0x1D, start 0x00, no final XOR, one bit at a time."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def command(counter: int, echo: int, steer_rad: float, status: int = 1) -> bytes:
    """LCC_Command: AliveCounter bits 8-11, CtrlStatus 12-15, EchoSampleTime 16-23, FyfDemand 24-41 (0 here),
    SteerAngleCmd 42-58 (signed, 1e-5 rad); the CRC over Data ID low, high byte and bytes 1..7 in byte 0."""
    raw = (counter & 0xF) << 8 | status << 12 | echo << 16 | (round(steer_rad / 1e-5) & 0x1FFFF) << 42
    body = raw.to_bytes(8, "little")[1:]
    return bytes([crc8_p1(bytes([COMMAND_DATA_ID & 0xFF, COMMAND_DATA_ID >> 8]) + body)]) + body


def sensor_fields(data: bytes) -> tuple[int, float]:
    """SampleTime (bits 12-19) and SteerWheelReq (bits 35-46, signed, 1e-4 rad) of a VDM_Sensors payload."""
    raw = int.from_bytes(data, "little")
    req = raw >> 35 & 0xFFF
    return raw >> 12 & 0xFF, ((req ^ 0x800) - 0x800) * 1e-4


class ForeignController:
    """Answers the n-th VDM_Sensors frame with a command ``reply_ns`` later, made faulty as ``faults[n]`` says:

    crc: wrong CRC; short: 7 bytes; repeat: the previous frame again; jump: counter + 5; lost: counter + 2;
    c15: counter 15. Like a real sender, every frame it makes takes the next counter value (a corrupted or
    short frame too); ``repeat`` and ``c15`` take none. The command steers as the driver asks."""

    def __init__(self, clock: VirtualClock, faults: dict[int, str], reply_ns: int = 2 * MS) -> None:
        self.clock, self.faults, self.reply_ns = clock, faults, reply_ns
        self.counter = 0
        self.n = 0
        self.last = b""
        self.sent = 0  # commands delivered to the vehicle
        self.deliver = None

    def on_vehicle_frame(self, frame: Frame) -> None:
        if frame.can_id != SENSORS_ID:
            return
        kind = self.faults.get(self.n, "ok")
        self.n += 1
        echo, steer = sensor_fields(frame.data)
        if kind == "repeat":
            data = self.last
        elif kind == "c15":
            data = command(15, echo, steer)
        else:
            self.counter += {"jump": 4, "lost": 1}.get(kind, 0)
            data = command(self.counter % 15, echo, steer)
            self.counter += 1
            if kind == "crc":
                data = bytes([data[0] ^ 0xA5]) + data[1:]
            elif kind == "short":
                data = data[:7]
        if kind not in ("crc", "short"):
            self.last = data
        self.clock.call_at(self.clock.now() + self.reply_ns, lambda: self._send(data))

    def _send(self, data: bytes) -> None:
        self.sent += 1
        self.deliver(Frame(COMMAND_ID, data))


FAULTS = {10: "crc", 20: "repeat", 30: "jump", 40: "lost", 50: "short", 60: "c15", 70: "crc", 71: "crc"}
# Worked out by hand from the receiver's rules (docs/protocol.md): a frame lost to a bad CRC or length leaves a
# counter gap of 2 before the next one (OK_SOME_LOST, used); counter 15 is a wrong sequence; two errors within the
# window of four make the receiver INVALID, and the next frame (counter + 3) is a wrong sequence, so the three
# intact frames after it are not used until the errors have left the window.
EXPECTED = {"WRONG_CRC": 3, "OK_SOME_LOST": 3, "REPEATED": 1, "WRONG_SEQUENCE": 3, "WRONG_LENGTH": 1,
            "INVALID_STATE": 3}


def run_foreign(preset: str | None, faults: dict[int, str]) -> tuple[dict, ForeignController]:
    """The vehicle ECU (on the emulated ``preset``, or on the wire for None) against the foreign controller, 1 s
    of the single lane change on a virtual clock."""
    db = load_database()
    contract = Contract.from_database(db)
    clock = VirtualClock()
    foreign = ForeignController(clock, faults)
    spec = VehicleSpec(scenario=get_manoeuvre("slc"), preset=None if preset is None else get_preset(preset),
                       duration_s=1.0)
    vehicle = make_vehicle(clock, contract, db, spec, foreign.on_vehicle_frame, None, None)
    foreign.deliver = vehicle.on_frame
    vehicle.start()
    clock.run(until=spec.duration_ns)
    return vehicle.finish(), foreign


@pytest.mark.parametrize("preset", ["ideal", None], ids=["emulated", "wire"])
def test_a_foreign_command_stream_is_reported_by_kind_of_fault(preset):
    summary, foreign = run_foreign(preset, FAULTS)
    assert summary["e2e_errors"] == {"LCC_Command": EXPECTED}
    # every intact, in-sequence command after the first (which only starts the sequence) steered the car
    rejected = sum(n for kind, n in EXPECTED.items() if kind != "OK_SOME_LOST")
    assert summary["commands_applied"] == foreign.sent - 1 - rejected
    text = summary_text({**summary, "scenario": "slc", "mode": "virtual-time", "duration_s": 1.0})
    assert "E2E errors 14, fallback events" in text
    assert ("E2E errors by kind: LCC_Command: INVALID_STATE 3, OK_SOME_LOST 3, REPEATED 1, WRONG_CRC 3, "
            "WRONG_LENGTH 1, WRONG_SEQUENCE 3") in text


@pytest.mark.parametrize("preset", ["ideal", None], ids=["emulated", "wire"])
def test_a_clean_foreign_stream_has_no_e2e_errors_and_every_command_after_the_first_applied(preset):
    summary, foreign = run_foreign(preset, {})
    assert summary["e2e_errors"] == {}
    assert foreign.sent == 100 and summary["commands_applied"] == 99
    assert summary["fallback_events"] == {"vehicle": 0}
    assert summary["loop_delay_s"]["min_s"] >= 0.002  # the foreign controller answered 2 ms after each sample


def test_on_the_wire_a_command_takes_effect_when_it_is_received():
    summary, _ = run_foreign(None, {})
    d = summary["loop_delay_s"]
    assert d["min_s"] == d["max_s"] == 0.002  # no emulated frame times: exactly the controller's answer time
    assert summary["bus_timing"] == "wire" and summary["bus"]["name"] == "wire"
    # samples at 0, 10, ..., 1000 ms all go out at once; the answer to the last one comes after the run's end
    assert summary["frames"] == {"LCC_Command": 100, "VDM_Chassis": 101, "VDM_Sensors": 101}
    assert summary["bus_load"] is None and summary["response_s"] is None  # the wire's, which it cannot see
    emulated, _ = run_foreign("ideal", {})
    assert emulated["loop_delay_s"]["min_s"] > 0.002  # the emulated frames add their length on the bus
    assert "bus_timing" not in emulated  # virtual time is always emulated: the summary of canhil sim as it was


# -- real time, python-can's virtual interface: the receive timestamps ------------------------------------------

STAMP_AFTER_S = 0.004  # the foreign controller stamps its command this long after it got the sample...
SEND_AFTER_S = 0.012  # ...and sends it this much later: only the stamp can make the loop delay shorter


@contextmanager
def foreign_thread(channel: str, stamp: bool) -> Iterator[None]:
    """A foreign controller thread on python-can's virtual bus ``channel``: it answers every VDM_Sensors frame
    SEND_AFTER_S later; its bus keeps the timestamps its sender sets (epoch seconds, as SocketCAN gives:
    STAMP_AFTER_S after the sample arrived), or sets none (0.0: not on this host's clock)."""
    stop = threading.Event()

    def foreign() -> None:
        counter = 0
        with can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as bus:
            while not stop.is_set():
                msg = bus.recv(0.05)
                if msg is None or msg.arbitration_id != SENSORS_ID:
                    continue
                got = time.time()
                echo, steer = sensor_fields(bytes(msg.data))
                time.sleep(SEND_AFTER_S)
                bus.send(can.Message(arbitration_id=COMMAND_ID, data=command(counter, echo, steer),
                                     is_extended_id=False, timestamp=got + STAMP_AFTER_S if stamp else 0.0))
                counter = (counter + 1) % 15

    thread = threading.Thread(target=foreign)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(10)


def run_stamped(stamp: bool) -> dict:
    """The wire vehicle ECU in real time (half speed) against the foreign controller thread."""
    channel = f"canhil-wire-test-{stamp}"
    spec = VehicleSpec(scenario=get_manoeuvre("slc"), preset=None, duration_s=1.0)
    with foreign_thread(channel, stamp):
        try:
            return run_realtime(spec, "virtual", channel, clock=RealTimeClock(2.0, max_lateness_ns=ns(0.05)))
        except LatenessError as exc:
            pytest.skip(f"the host stalled the real-time run beyond its bound: {exc}")


@pytest.mark.slow
def test_on_the_wire_the_loop_delay_ends_at_the_receive_timestamp():
    s = run_stamped(stamp=True)
    assert s["commands_applied"] > 20 and s["unstamped_commands"] == 0
    # The stamp is at least STAMP_AFTER_S after the sample and the command was handled at least SEND_AFTER_S
    # after it (sleeps never end early); at time scale 2 an emulated second is two wall seconds.
    d, late = s["loop_delay_s"], s["apply_lateness_s"]
    assert d["min_s"] >= STAMP_AFTER_S / 2
    assert late["min_s"] >= (SEND_AFTER_S - STAMP_AFTER_S) / 2
    text = summary_text({**s, "scenario": "slc"})
    assert "bus wire: the wire's own timing, no emulation" in text
    assert "loop delay (sampling -> command received (its receive timestamp))" in text


@pytest.mark.slow
def test_a_receive_timestamp_off_the_host_clock_is_counted_and_the_command_taken_as_received_when_handled():
    s = run_stamped(stamp=False)
    assert s["commands_applied"] > 20
    assert s["unstamped_commands"] == s["frames"]["LCC_Command"]
    assert s["apply_lateness_s"]["max_s"] == 0
    assert s["loop_delay_s"]["min_s"] >= SEND_AFTER_S / 2  # what the foreign controller took, all of it
    assert "had a receive timestamp off this host's clock" in summary_text({**s, "scenario": "slc"})


# -- the command line --------------------------------------------------------------------------------------------

def test_canhil_vehicle_runs_on_the_wire_and_says_whose_timing(capsys, tmp_path):
    trace = tmp_path / "wire.log"
    assert main(["vehicle", "--interface", "virtual", "--channel", "canhil-wire-cli", "--bus", "wire",
                 "--duration", "0.3", "--max-lateness", "1", "--json", "--trace", str(trace), "--law", "hinf"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["bus_timing"] == "wire" and s["bus"]["restbus"] is False
    assert s["commands_applied"] == 0 and s["u_max_n"] == 1125.0  # nobody answered; the limit is the law's
    assert s["frames"] == {"VDM_Chassis": 31, "VDM_Sensors": 31}  # at 0, 10, ..., 300 ms
    lines = trace.read_text().splitlines()
    assert len(lines) == 62 and all(" can0 1A0#" in line or " can0 1A2#" in line for line in lines)


@pytest.mark.slow
def test_canhil_vehicle_on_the_wire_judges_the_run_without_a_delay_bound_it_cannot_know(capsys, tmp_path):
    junit = tmp_path / "dut.xml"
    with foreign_thread("canhil-wire-junit", stamp=True):
        main(["vehicle", "--interface", "virtual", "--channel", "canhil-wire-junit", "--bus", "wire",
              "--duration", "1", "--max-lateness", "1", "--u-max", "1125", "--junit", str(junit), "--json"])
    s = json.loads(capsys.readouterr().out)
    assert s["commands_applied"] > 20
    checks = {c["name"]: c for c in s["verdict"]["checks"]}
    assert checks["loop_delay_bound"]["status"] == "skipped"  # the wire's own timing: no analytical bound
    assert "no analytical bound" in checks["loop_delay_bound"]["message"]
    assert checks["limits_respected"]["status"] == "passed"  # |FyfDemand| 0 ≤ the 1125 N it was told
    assert "canhil vehicle slc wire" in junit.read_text()


def test_canhil_vehicle_on_an_emulated_bus_says_so(capsys):
    assert main(["vehicle", "--interface", "virtual", "--channel", "canhil-wire-cli2", "--bus", "ideal",
                 "--duration", "0.2", "--max-lateness", "1"]) == 0
    assert "scenario slc, bus ideal: emulated at 1000 kbit/s (real-time, " in capsys.readouterr().out


def test_the_live_view_is_refused_on_the_wire_with_the_reason(capsys):
    assert main(["vehicle", "--interface", "virtual", "--channel", "canhil-wire-view", "--bus", "wire",
                 "--view", "0"]) != 0
    err = capsys.readouterr().err
    assert "not built for --bus wire" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv", [["sim", "--bus", "wire"], ["sweep", "--bus", "wire"],
                                  ["synth", "--bus", "wire"]])
def test_the_wire_is_refused_where_the_bus_is_emulated(capsys, argv):
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert "'wire' is a real bus with its own timing" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_presets_file_cannot_redefine_the_wire(capsys, tmp_path):
    presets = tmp_path / "mine.toml"
    presets.write_text("[wire]\nbitrate = 500000\n")
    assert main(["sim", "--bus", "ideal", "--presets", str(presets)]) != 0
    err = capsys.readouterr().err
    assert "mine.toml" in err and "'wire' is reserved" in err
