"""Intrusion-detection checks of the trace review, on hand-made frame streams and on attacked runs."""

from __future__ import annotations

import pytest

from canhil.bus.candump import LogFrame
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract, build_codecs
from canhil.errors import InputError
from canhil.secure.keys import Key
from canhil.secure.secoc import SecOCSender
from canhil.trace.ids import IntrusionDetector, retry_gaps
from canhil.trace.reader import LogReader
from canhil.trace.review import Reviewer

KEY = Key(bytes(range(16)))


@pytest.fixture(scope="module")
def db():
    return load_database(default_dbc_path())


def command_frames(db, n: int, start: float = 0.0, period: float = 0.01) -> list[LogFrame]:
    codec = Contract.from_database(db).command
    values = {"FyfDemand": 0.0, "SteerAngleCmd": 0.0, "EchoSampleTime": 0, "CtrlStatus": 1}
    return [LogFrame(0, start + i * period, "can0", codec.frame_id, False, codec.encode(values, counter=i % 15))
            for i in range(n)]


def test_a_clean_stream_raises_no_alert(db):
    ids = IntrusionDetector(build_codecs(db))
    for f in command_frames(db, 50):
        ids.add(f)
    assert ids.result()["alerts"] == []


def test_frames_between_the_real_ones_and_repeated_counters_are_flagged(db):
    ids = IntrusionDetector(build_codecs(db))
    frames = command_frames(db, 20)
    injected = [f._replace(timestamp=f.timestamp + 0.0003) for f in frames[5:10]]  # same counter, 0.3 ms later
    for f in sorted(frames + injected, key=lambda f: f.timestamp):
        ids.add(f)
    r = ids.result()
    assert r["too_fast"] == {"LCC_Command": 5} and r["counter"] == {"LCC_Command": {"repeated": 5}}


def test_unknown_identifiers_are_listed(db):
    ids = IntrusionDetector(build_codecs(db))
    ids.add(LogFrame(0, 0.0, "can0", 0x000, False, bytes(8)))
    ids.add(LogFrame(0, 0.1, "can0", 0x000, False, bytes(8)))
    assert ids.result()["unknown_ids"] == {"000": 2}


def test_secured_frames_freshness_and_mac_checks_and_the_review_sees_the_authentic_pdu(db):
    codec = Contract.from_database(db).command
    sender = SecOCSender(codec.frame_id, KEY)
    frames = [f._replace(data=sender.protect(f.data), fd_flags=1) for f in command_frames(db, 30)]
    replayed = frames[3]._replace(timestamp=frames[20].timestamp + 0.0002)
    forged = frames[25]._replace(timestamp=frames[25].timestamp + 0.0002,
                                 data=frames[25].data[:-3] + b"\x00\x00\x00")
    stream = sorted([*frames, replayed, forged], key=lambda f: f.timestamp)
    reviewer = Reviewer(db, keys={"LCC_Command": KEY})
    for f in stream:
        reviewer.add(f)
    r = reviewer.result()
    ids = r["intrusion"]
    assert ids["secured_frames"] == {"LCC_Command": 32}
    assert ids["mac_failures"] == {"LCC_Command": {"stale": 1, "mac": 1}}
    assert ids["freshness"]["LCC_Command"]["backwards"] == 1  # the replay's freshness goes back
    assert ids["too_fast"] == {"LCC_Command": 2}
    command = next(m for m in r["messages"] if m["name"] == "LCC_Command")
    assert "WRONG_LENGTH" not in command["e2e"]  # reviewed as the 8-byte authentic PDU


def test_an_error_burst_of_32_with_the_command_overdue_suggests_bus_off(db):
    ids = IntrusionDetector(build_codecs(db))
    for f in command_frames(db, 5):
        ids.add(f)
    t = 0.05
    for i in range(32):
        ids.add(LogFrame(0, t + i * 0.0001, "can0", 0x20000088, True, bytes(8), error=True))
    ids.add(LogFrame(0, 0.07, "can0", 0x1A0, False, bytes(8)))  # the bus goes on without the command
    r = ids.result()
    assert r["error_bursts"] == 1 and r["bus_off_suspected"] == 1
    assert r["error_burst_targets"] == {"LCC_Command": 1}


@pytest.mark.slow
def test_review_flags_an_attacked_run(tmp_path):
    from canhil.cli import main

    log = tmp_path / "wire.log"
    assert main(["sim", "--bus", "ideal", "--scenario", "step", "--duration", "2", "--attack", "injection:1-1.3",
                 "--attack", "busoff:1.5-1.7", "--trace", str(log)]) == 0
    reviewer = Reviewer(load_database(default_dbc_path()))
    reviewer.add_all(LogReader(log))
    ids = reviewer.result()["intrusion"]
    assert ids["too_fast"]["LCC_Command"] == 30 and ids["counter"]["LCC_Command"]["repeated"] == 30
    assert ids["bus_off_suspected"] >= 15 and ids["error_burst_targets"] == {"LCC_Command": ids["error_bursts"]}


def test_every_frame_of_a_keyed_message_is_verified_whatever_its_shape(db):
    """A classical (unsecured) command or one of the wrong length is rejected by the vehicle's SecOC receiver:
    the review counts it as a SecOC failure and keeps it out of everything it says about the controller."""
    codec = Contract.from_database(db).command
    sender = SecOCSender(codec.frame_id, KEY)
    frames = [f._replace(data=sender.protect(f.data), fd_flags=1) for f in command_frames(db, 30)]
    forged = codec.encode({"FyfDemand": 3000.0, "SteerAngleCmd": 0.02, "EchoSampleTime": 0, "CtrlStatus": 1},
                          counter=5)
    classical = frames[10]._replace(timestamp=frames[10].timestamp + 0.0002, data=forged, fd_flags=None)
    padded = frames[20]._replace(timestamp=frames[20].timestamp + 0.0002, data=forged + bytes(8))  # 16 bytes
    reviewer = Reviewer(db, keys={"LCC_Command": KEY})
    for f in sorted([*frames, classical, padded], key=lambda f: f.timestamp):
        reviewer.add(f)
    r = reviewer.result()
    assert r["intrusion"]["mac_failures"] == {"LCC_Command": {"length": 2}}
    assert r["saturation"]["max_abs_fyf_demand"] == 0.0  # the forged 3000 N never counts
    command = next(m for m in r["messages"] if m["name"] == "LCC_Command")
    assert command["e2e"] == {} and command["count"] == 29 and command["secoc_unused"] == 3  # and the first frame


def test_without_a_key_secured_frames_are_used_unverified_and_the_review_says_so(db):
    codec = Contract.from_database(db).command
    sender = SecOCSender(codec.frame_id, KEY)
    reviewer = Reviewer(db)
    for f in command_frames(db, 10):
        reviewer.add(f._replace(data=sender.protect(f.data), fd_flags=1))
    r = reviewer.result()
    assert r["intrusion"]["secured_unverified"] == {"LCC_Command": 10}
    assert any("not verified (LCC_Command 10)" in n for n in r["notes"])


def test_the_burst_gap_is_each_messages_worst_case_retransmission(tmp_path):
    """Three 10 ms messages at 125 kbit/s, hand-computed with the revised analysis (worst-case lengths: 8 bytes
    135 bits, 1 byte 65 bits): R_A = B 135 + C 135 = 270 bits; R_B = B 65 + A 135 + C 135 = 335; R_C = A 135 + B
    135 + C 65 = 335; each gap adds the longest error frame (23 bits) and the suspend (8 bits)."""
    dbc = tmp_path / "three.dbc"
    dbc.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: N\n\n'
                   'BO_ 256 A: 8 N\n SG_ a : 0|8@1+ (1,0) [0|255] "" N\n\n'
                   'BO_ 512 B: 8 N\n SG_ b : 0|8@1+ (1,0) [0|255] "" N\n\n'
                   'BO_ 768 C: 1 N\n SG_ c : 0|8@1+ (1,0) [0|255] "" N\n\n'
                   'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;\nBA_DEF_DEF_ "GenMsgCycleTime" 0;\n'
                   'BA_ "GenMsgCycleTime" BO_ 256 10;\nBA_ "GenMsgCycleTime" BO_ 512 10;\n'
                   'BA_ "GenMsgCycleTime" BO_ 768 10;\n')
    codecs = build_codecs(load_database(dbc))
    gaps = retry_gaps(codecs, set(), 125_000, 125_000)
    assert {n: round(g.gap_s * 125_000, 9) for n, g in gaps.items()} == {"A": 301, "B": 366, "C": 366}
    with pytest.raises(InputError, match="needs 335 % of the bus at 10000 bit/s"):  # 335 bits per 100
        retry_gaps(codecs, set(), 10_000, 10_000)
    for bitrate, derived in ((125_000, True), (10_000, False), (None, False)):  # None: the fixed 5 ms
        ids = IntrusionDetector(codecs, bitrate=bitrate)
        ids.add(LogFrame(0, 0.05, "can0", 0x20000088, True, bytes(8), error=True))
        assert ids.result()["burst_gap"]["derived_from_bus"] is derived


def test_a_burst_of_64_errors_is_two_bus_offs(db):
    ids = IntrusionDetector(build_codecs(db))
    for i in range(64):
        ids.add(LogFrame(0, 0.05 + i * 0.0001, "can0", 0x20000088, True, bytes(8), error=True))
    r = ids.result()
    assert r["error_bursts"] == 1 and r["bus_off_suspected"] == 2
