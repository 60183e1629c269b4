"""``docs/protocol.md`` says what the DBC and the code do, number for number.

Every table of frames, signals and byte layouts in the document is rendered here from ``dbc/canhil.dbc`` (read
with cantools, not with canhil's codec) and must appear in it verbatim; every figure of its "Numbers" table is
compared with the code that uses it; the worked examples are encoded by canhil's codec and checked with a
bitwise CRC written here. So the document cannot go stale: change the DBC or a timeout and this test names the
line of the document to change.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cantools
import pytest

from canhil.clock import VirtualClock
from canhil.codec import e2e
from canhil.codec.dbc import default_dbc_path
from canhil.codec.messages import Contract
from canhil.control.inner import PI_INTEGRAL_RATE, PI_PROPORTIONAL
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec, make_controller
from canhil.ecu.wire import MAX_STAMP_AGE_S
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.params import VehicleParams

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
MESSAGES = ("VDM_Sensors", "LCC_Command", "VDM_Chassis")


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    return cantools.database.load_file(default_dbc_path())


def data_id(message) -> int:
    return int(message.dbc.attributes["E2E_DataID"].value)


def crc8(data: bytes, crc: int = 0x00) -> int:
    """CRC-8, polynomial 0x1D, most significant bit first, no final XOR: one bit at a time."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def number(value: float) -> str:
    return f"{value:g}"


# -- what the document must contain, rendered from the DBC ------------------------------------------------------

def frames_table(db) -> str:
    rows = ["| message | identifier | DLC | period | sender → receiver | E2E Data ID | Data ID bytes (low, high) |",
            "|---|---|---|---|---|---|---|"]
    for name in MESSAGES:
        m = db.get_message_by_name(name)
        did = data_id(m)
        receivers = sorted({r for s in m.signals for r in s.receivers})
        rows.append(f"| `{name}` | 0x{m.frame_id:03X} ({m.frame_id}), 11-bit | {m.length} | {m.cycle_time} ms | "
                    f"{', '.join(m.senders)} → {', '.join(receivers)} | {did} = 0x{did:04X} | "
                    f"0x{did & 0xFF:02X}, 0x{did >> 8:02X} |")
    return "\n".join(rows)


def signals_table(db, name: str) -> str:
    m = db.get_message_by_name(name)
    rows = ["| signal | start bit | length | byte order | type | scale | offset | range | unit | meaning |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for s in m.signals:
        assert s.byte_order == "little_endian"  # what the document explains; a Motorola signal needs more words
        kind = "signed" if s.is_signed else "unsigned"
        comment = (s.comment or "").replace("|", "\\|")
        rows.append(f"| `{s.name}` | {s.start} | {s.length} | little-endian | {kind} | {number(s.scale)} | "
                    f"{number(s.offset)} | {number(s.minimum)} … {number(s.maximum)} | {s.unit or ''} | {comment} |")
    return "\n".join(rows)


def layout_table(db, name: str) -> str:
    """Byte by byte, bit 7 (most significant) first: which bit of which signal sits there."""
    m = db.get_message_by_name(name)
    owner: dict[int, str] = {}
    for s in m.signals:
        for k in range(s.length):
            owner[s.start + k] = f"{s.name} {k}"
    rows = ["| byte | bit 7 | bit 6 | bit 5 | bit 4 | bit 3 | bit 2 | bit 1 | bit 0 |",
            "|---|---|---|---|---|---|---|---|---|"]
    for byte in range(m.length):
        cells = [owner.get(byte * 8 + bit, "—") for bit in range(7, -1, -1)]
        rows.append(f"| {byte} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


EXAMPLES = {
    "VDM_Sensors": ({"YawRate": 0.05, "SteerWheelReq": 0.02, "LatAccel": 1.5, "VehSpeed": 30.0,
                     "SampleTime": 120}, 5),
    "LCC_Command": ({"CtrlStatus": 1, "EchoSampleTime": 120, "FyfDemand": -350.5, "SteerAngleCmd": 0.01234}, 7),
}


def example_block(db, name: str) -> str:
    """A worked example: physical values, the payload canhil sends for them, the CRC's input and the CRC."""
    contract = Contract.load()
    codec = {"VDM_Sensors": contract.sensors, "LCC_Command": contract.command}[name]
    values, counter = EXAMPLES[name]
    payload = codec.encode(values, counter=counter)
    m = db.get_message_by_name(name)
    assert db.decode_message(name, payload, decode_choices=False) == pytest.approx(
        {**values, "Crc": payload[0], "AliveCounter": counter})
    did = data_id(m)
    crc_input = bytes([did & 0xFF, did >> 8]) + payload[1:]
    assert crc8(crc_input) == payload[0]  # canhil's CRC is the bitwise one written above
    shown = ", ".join(f"{k} {number(v)}" for k, v in values.items())
    return "\n".join([f"{name} (0x{m.frame_id:03X}), AliveCounter {counter}: {shown}",
                      f"payload, bytes 0..7  {payload.hex(' ').upper()}",
                      f"CRC input            {crc_input.hex(' ').upper()}   (Data ID low, Data ID high, bytes 1..7)",
                      f"CRC = byte 0         0x{payload[0]:02X}"])


def numbers(db) -> dict[str, str]:
    """The document's "Numbers" table as the code has them."""
    hinf = json.loads(default_controller_path("hinf").read_text())
    vehicle = hinf["vehicle"]
    params = VehicleParams()
    receiver = Contract.load().command.receiver()
    wrap = Contract.load().sample_time_wrap_ms
    cycle = {db.get_message_by_name(n).cycle_time for n in MESSAGES}
    assert len(cycle) == 1
    # the defaults canhil vehicle and canhil controller run with
    vehicle_spec = VehicleSpec(scenario=get_manoeuvre("slc"), preset=None)
    controller_spec = ControllerSpec(controller=load_controller(default_controller_path("hinf")))
    # the limit the controller ECU of a default run really uses (it follows the sensor period)
    ecu = make_controller(VirtualClock(), Contract.load(default_dbc_path()), controller_spec, lambda frame: None)
    data_timeout_ms = round(ecu.cfg.data_timeout_ns / 1e6)
    return {
        "CRC polynomial": f"0x{e2e._POLY:02X}",
        "CRC start value": "0x00",
        "CRC final XOR": "0x00",
        'CRC of the ASCII bytes "123456789" (start 0x00, no final XOR)': f"0x{crc8(b'123456789'):02X}",
        'CRC-8/SAE-J1850 check value of "123456789" (start 0xFF, final XOR 0xFF)':
            f"0x{e2e.crc8_sae_j1850(b'123456789'):02X}",
        "alive counter": f"0 … {e2e.COUNTER_MAX}, then 0 again",
        "largest counter step accepted (more frames lost: wrong sequence)": str(receiver.max_delta),
        "receiver window (results kept)": str(receiver._window.maxlen),
        "usable results needed for VALID": str(receiver.min_ok),
        "errors tolerated in the window while VALID": str(receiver.max_errors_valid),
        "period of every control message": f"{cycle.pop()} ms",
        "vehicle: command timeout (then the driver steers)": f"{round(vehicle_spec.command_timeout_s * 1000)} ms",
        "canhil's controller: sensor data timeout (then FALLBACK)": f"{data_timeout_ms} ms",
        "SampleTime wrap": f"{wrap} ms",
        "receive timestamps further than this from the host's clock are not used": f"{number(MAX_STAMP_AGE_S)} s",
        "wheelbase l": f"{number(params.lf + params.lr)} m",
        "stability factor kus": f"{number(params.kus)} s²/m²",
        "front axle force limit u_max": f"{number(hinf['u_max'])} N",
        "front cornering stiffness Cf": f"{vehicle['cf']:.0f} N/rad",
        "road-wheel angle limit": f"{number(vehicle['steer_max'])} rad",
        "H∞ SOF gain on r − r_d": f"{hinf['K'][1]:.0f} N/(rad/s)",
        "H∞ SOF gain on ∫(r − r_d)": f"{hinf['K'][2]:.0f} N/rad",
        "force loop p1·Cf": number(PI_PROPORTIONAL),
        "force loop p2·Cf": f"{number(PI_INTEGRAL_RATE)} 1/s",
    }


def numbers_in_doc(doc: str) -> dict[str, str]:
    section = doc[doc.index("## Numbers"):]
    rows = re.findall(r"^\| (.+?) \| (.+?) \|$", section, flags=re.M)
    return {k: v for k, v in rows if k not in ("quantity",) and not k.startswith("---")}


# -- the checks ---------------------------------------------------------------------------------------------------

def test_the_frames_table_is_the_dbc(doc, db):
    assert frames_table(db) in doc


@pytest.mark.parametrize("name", MESSAGES)
def test_every_signal_of_the_control_messages_is_in_the_document_as_the_dbc_has_it(doc, db, name):
    assert signals_table(db, name) in doc


@pytest.mark.parametrize("name", MESSAGES)
def test_the_byte_layout_drawn_is_the_dbc(doc, db, name):
    assert layout_table(db, name) in doc


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_the_worked_examples_are_what_canhil_sends_and_their_crc_is_right(doc, db, name):
    assert example_block(db, name) in doc


def test_every_number_of_the_numbers_table_is_the_code(doc, db):
    assert numbers_in_doc(doc) == numbers(db)


def test_canhils_crc_is_the_one_the_document_describes():
    # start 0x00, no final XOR, over Data ID low, Data ID high, bytes 1..7: for payloads of every byte value
    for did in (2833, 3105, 2834, 0, 0xFFFF):
        for k in range(256):
            body = bytes((k * 37 + 11 * i) & 0xFF for i in range(7))
            assert e2e.p1_crc(did, body) == crc8(bytes([did & 0xFF, did >> 8]) + body)
    assert crc8(b"123456789", 0xFF) ^ 0xFF == e2e.crc8_sae_j1850(b"123456789") == 0x4B  # the standard's check


def test_the_values_of_ctrlstatus_are_the_dbc(doc, db):
    choices = db.get_message_by_name("LCC_Command").get_signal_by_name("CtrlStatus").choices
    table = "\n".join(["| value | name | applied by the vehicle |", "|---|---|---|"]
                      + [f"| {v} | {choices[v]} | {'yes' if str(choices[v]) in ('ACTIVE', 'SATURATED') else 'no'} |"
                         for v in sorted(choices)])
    assert table in doc


def test_the_document_names_no_signal_the_dbc_does_not_have(doc, db):
    known = {s.name for n in MESSAGES for s in db.get_message_by_name(n).signals}
    named = set(re.findall(r"`([A-Z][a-z]+(?:[A-Z][a-z]*)+)`", doc))  # CamelCase, as the DBC names signals
    assert named - {"GenMsgCycleTime", "Baudrate"} <= known, named - known
