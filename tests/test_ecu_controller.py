"""The controller ECU on its own: E2E-faulty sensor data are caught and never used; FALLBACK and recovery.

A test sender plays VDM_Sensors/VDM_Chassis into the ECU on a virtual clock. "Never used" is checked by a frame
whose content would saturate the law if it were used: a valid copy of it saturates, a faulty one leaves no trace.
"""

from __future__ import annotations

import pytest

from canhil.bus.frame import Frame
from canhil.clock import VirtualClock
from canhil.codec.dbc import load_database
from canhil.codec.messages import Contract, CtrlStatus, MessageCodec
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.controller_ecu import ControllerConfig, ControllerEcu
from canhil.ecu.laws import PackagedLaw

MS = 1_000_000
ABSURD_YAW = 1.5  # rad/s: the law would demand far more than u_max


class Bench:
    """A controller ECU fed by a scripted sender; ``commands`` are the decoded LCC_Command frames."""

    def __init__(self, law: str = "hinf") -> None:
        db = load_database()
        self.contract = Contract.from_database(db)
        self.clock = VirtualClock()
        self.sent: list[Frame] = []
        self.ecu = ControllerEcu(self.clock, self.contract, PackagedLaw(load_controller(default_controller_path(law))),
                                 ControllerConfig(offset_ns=1 * MS), self.sent.append)
        self.sensors = MessageCodec.from_message(db.get_message_by_name("VDM_Sensors"))
        self.chassis = MessageCodec.from_message(db.get_message_by_name("VDM_Chassis"))
        self.tx = self.sensors.sender()  # the bench's own alive counters, as a vehicle ECU keeps them
        self.chassis_tx = self.chassis.sender()
        self.ecu.start()
        self._next_ms = 0
        self.history: dict[int, bytes] = {}  # sensor payload sent at each ms

    def values(self, t_ms: int, yaw: float = 0.02) -> dict[str, float]:
        return {"YawRate": yaw, "LatAccel": 0.5, "VehSpeed": 30.0, "SteerWheelReq": 0.01,
                "SampleTime": t_ms % 256}

    def play(self, until_ms: int, *, skip: frozenset[int] = frozenset(),
             special: dict[int, bytes] | None = None) -> None:
        """Sensor and chassis frames every 10 ms up to ``until_ms``; ``special[t]`` replaces the sensor frame."""
        special = special or {}
        start, self._next_ms = self._next_ms, until_ms
        for t in range(start, until_ms, 10):
            if t in skip:
                continue
            data = special[t] if t in special else self.sensors.encode(self.values(t), counter=self.tx.next_counter())
            self.history[t] = data
            chassis = self.chassis.encode({"FyfActual": 100.0, "LatVelocity": 0.0, "SteerAngleActual": 0.0},
                                          counter=self.chassis_tx.next_counter())
            self.clock.call_at(t * MS + 200_000, lambda d=data: self.deliver(self.sensors, d))
            self.clock.call_at(t * MS + 300_000, lambda d=chassis: self.deliver(self.chassis, d))
        self.clock.run(until=until_ms * MS)

    def deliver(self, codec: MessageCodec, data: bytes) -> None:
        self.ecu.on_frame(Frame(codec.frame_id, data, extended=codec.extended))

    @property
    def commands(self) -> list[dict[str, float]]:
        return [self.contract.command.decode(f.data) for f in self.sent]

    def statuses(self) -> list[str]:
        return [CtrlStatus(int(c["CtrlStatus"])).name for c in self.commands]


def absurd_frame(bench: Bench, t_ms: int, fault: str) -> bytes:
    """A sensor frame at ``t_ms`` whose yaw rate would saturate the law, damaged as ``fault`` says."""
    codec, values = bench.sensors, bench.values(t_ms, ABSURD_YAW)
    if fault == "repeat":  # the previous frame's counter again, with new (absurd) content
        return codec.encode(values, counter=(bench.tx.counter - 1) % 15)
    if fault == "skip":  # counter jumps far ahead
        return codec.encode(values, counter=(bench.tx.counter + 6) % 15)
    data = codec.encode(values, counter=bench.tx.next_counter())
    if fault == "valid":
        return data
    if fault == "crc":
        return bytes([data[0] ^ 0xFF]) + data[1:]
    if fault == "length":
        return data[:7]
    raise AssertionError(fault)


def test_valid_absurd_frame_does_saturate():
    """The probe works: if the absurd frame is valid, the law saturates right after it."""
    b = Bench()
    b.play(50)
    b.play(60, special={50: absurd_frame(b, 50, "valid")})
    assert "SATURATED" in b.statuses()
    assert max(abs(c["FyfDemand"]) for c in b.commands) == pytest.approx(b.ecu.law.u_max, abs=0.1)


@pytest.mark.parametrize("fault, kind", [("crc", "WRONG_CRC"), ("length", "WRONG_LENGTH"),
                                         ("repeat", "REPEATED"), ("skip", "WRONG_SEQUENCE")])
def test_faulty_frames_are_caught_and_never_used(fault, kind):
    b = Bench()
    b.play(50)
    b.play(200, special={50: absurd_frame(b, 50, fault)})
    assert b.ecu.e2e_errors[("VDM_Sensors", kind)] >= 1
    assert "SATURATED" not in b.statuses()
    assert max(abs(c["FyfDemand"]) for c in b.commands) < 0.5 * b.ecu.law.u_max


def test_a_caught_crc_fault_is_as_if_the_frame_never_came():
    a, ref = Bench(), Bench()
    a.play(50)
    ref.play(50)
    a.play(150, special={50: absurd_frame(a, 50, "crc")})
    ref.tx.next_counter()  # keep the reference sender's counter in step
    ref.play(150, skip=frozenset({50}))
    assert [c["FyfDemand"] for c in a.commands] == [c["FyfDemand"] for c in ref.commands]


def test_stale_replayed_frame_is_not_used():
    """An old frame replayed (old counter, old sample) never makes EchoSampleTime go backwards."""
    b = Bench()
    b.play(100)
    b.play(160, special={100: b.history[20]})  # the frame of 20 ms replayed, counter and all
    echoes = [int(c["EchoSampleTime"]) for c, s in zip(b.commands, b.statuses()) if s == "ACTIVE"]
    assert all(e2 >= e1 for e1, e2 in zip(echoes, echoes[1:]))
    assert sum(n for (msg, _), n in b.ecu.e2e_errors.items() if msg == "VDM_Sensors") >= 1


def test_missing_sensor_data_enters_fallback_and_recovers():
    b = Bench()
    b.play(100)
    assert b.statuses()[-1] == "ACTIVE"
    b.play(300, skip=frozenset(range(100, 200, 10)))  # 100 ms of silence, then data again
    statuses = b.statuses()
    assert "FALLBACK" in statuses and statuses[-1] == "ACTIVE"
    assert b.ecu.fallback_events == 1
    fallback = [c for c, s in zip(b.commands, statuses) if s == "FALLBACK"]
    assert all(c["FyfDemand"] == 0 for c in fallback)
    assert b.ecu.e2e_errors[("VDM_Sensors", "NO_NEW_DATA")] == 1


def test_no_data_at_start_is_init_not_fallback():
    b = Bench()
    b.clock.run(until=50 * MS)
    assert set(b.statuses()) == {"INIT"} and b.ecu.fallback_events == 0
