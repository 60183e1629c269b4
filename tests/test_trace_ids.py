"""Intrusion-detection checks of the trace review, on hand-made frame streams and on attacked runs."""

from __future__ import annotations

import pytest

from canhil.bus.candump import LogFrame
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract, build_codecs
from canhil.secure.keys import Key
from canhil.secure.secoc import SecOCSender
from canhil.trace.ids import IntrusionDetector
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
