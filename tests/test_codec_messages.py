"""Per-message codecs: agreement with cantools, round trips, E2E on the control messages."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canhil.codec import Contract, E2EStatus, build_codecs, load_database, sample_time_ms
from canhil.errors import E2EError, InputError

DB = load_database()
CODECS = build_codecs(DB)


def physical(spec, draw_fraction: float) -> float:
    lo, hi = spec.raw_bounds()
    return (lo + round(draw_fraction * (hi - lo))) * spec.scale + spec.offset


@pytest.mark.parametrize("codec", CODECS.values(), ids=lambda c: c.name)
def test_decode_agrees_with_cantools_on_random_payloads(codec):
    rnd = random.Random(codec.frame_id)
    for _ in range(300):
        data = bytes(rnd.randrange(256) for _ in range(codec.length))
        assert codec.decode(data, check=False) == codec.message.decode(data, decode_choices=False)


@pytest.mark.parametrize("codec", [c for c in CODECS.values() if c.data_id is None], ids=lambda c: c.name)
def test_encode_agrees_with_cantools(codec):
    rnd = random.Random(codec.frame_id + 1)
    for _ in range(100):
        values = {s.name: physical(s, rnd.random()) for s in codec.signals}
        assert codec.encode(values) == codec.message.encode(values, scaling=True, strict=True)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_control_messages_round_trip_within_resolution(data):
    contract = Contract.from_database(DB)
    for codec in (contract.sensors, contract.chassis, contract.command):
        values = {}
        for spec in codec.signals:
            if spec.name in ("Crc", "AliveCounter"):
                continue
            label = f"{codec.name}.{spec.name}"
            values[spec.name] = data.draw(st.floats(spec.minimum, spec.maximum), label=label)
        payload = codec.encode(values, counter=3)
        decoded = codec.decode(payload)
        assert decoded["AliveCounter"] == 3
        for name, value in values.items():
            assert abs(decoded[name] - value) <= codec.by_name[name].scale / 2 + 1e-9, name
        assert codec.verify(payload) is None


def test_the_sender_rolls_the_alive_counter_over_0_to_14_and_the_codec_keeps_no_state():
    codec = Contract.from_database(DB).chassis
    values = {"FyfActual": 1000.0, "LatVelocity": 0.1, "SteerAngleActual": 0.01}
    tx = codec.sender()
    counters = [codec.decode(codec.encode(values, counter=tx.next_counter()))["AliveCounter"] for _ in range(17)]
    assert counters == list(range(15)) + [0, 1]
    other = codec.sender()  # a second stream of the same message (another ECU) starts on its own
    assert other.next_counter() == 0 and tx.next_counter() == 2
    assert codec.encode(values, counter=7) == codec.encode(values, counter=7)  # same input, same frame
    with pytest.raises(InputError, match="needs its alive counter"):
        codec.encode(values)


def test_physics_ranges_are_covered():
    contract = Contract.from_database(DB)
    fyf = contract.command.by_name["FyfDemand"]
    assert fyf.scale <= 0.1 and fyf.maximum >= 5000 and fyf.minimum <= -5000
    assert contract.sensors.by_name["YawRate"].scale <= 1e-4
    for codec, name in ((contract.command, "SteerAngleCmd"), (contract.chassis, "SteerAngleActual")):
        assert codec.by_name[name].maximum >= 0.35  # the road-wheel angle limit


def test_wrong_length_names_message_and_lengths():
    sensors = Contract.from_database(DB).sensors
    with pytest.raises(E2EError, match=r"^VDM_Sensors: length 7, expected 8$") as info:
        sensors.decode(bytes(7))
    assert info.value.kind == "WRONG_LENGTH"
    assert sensors.verify(bytes(9)) is E2EStatus.WRONG_LENGTH


def test_bad_crc_is_an_error_naming_the_message():
    command = Contract.from_database(DB).command
    payload = bytearray(command.encode({"FyfDemand": -812.5, "SteerAngleCmd": 0.02, "CtrlStatus": 1,
                                        "EchoSampleTime": 40}, counter=0))
    payload[4] ^= 0x01
    with pytest.raises(E2EError, match="LCC_Command: CRC") as info:
        command.decode(bytes(payload))
    assert info.value.kind == "WRONG_CRC"
    assert command.verify(bytes(payload)) is E2EStatus.WRONG_CRC
    assert command.decode(bytes(payload), check=False)["EchoSampleTime"] == 40


def test_out_of_range_is_refused_or_clamped():
    sensors = Contract.from_database(DB).sensors
    values = {"YawRate": 2.5, "LatAccel": 0.0, "VehSpeed": 30.0, "SteerWheelReq": 0.0, "SampleTime": 3}
    with pytest.raises(InputError, match=r"VDM_Sensors\.YawRate = 2\.5 rad/s is outside"):
        sensors.encode(values, counter=0)
    payload = sensors.encode(values, counter=0, clamp=True)
    assert sensors.decode(payload)["YawRate"] == pytest.approx(1.6383)
    with pytest.raises(InputError, match="no value for signal 'VehSpeed'"):
        sensors.encode({k: v for k, v in values.items() if k != "VehSpeed"} | {"YawRate": 0.0}, counter=0)
    with pytest.raises(InputError, match="not finite"):
        sensors.encode({**values, "YawRate": float("nan")}, counter=0)


def test_sample_time_wraps_at_the_dbc_width():
    contract = Contract.from_database(DB)
    assert contract.sample_time_wrap_ms == 256
    assert sample_time_ms(1_234_567_890) == 1234 % 256
    assert sample_time_ms(255_999_999) == 255 and sample_time_ms(256_000_000) == 0


def test_receiver_from_codec_uses_data_id_and_cycle_time():
    sensors = Contract.from_database(DB).sensors
    rx = sensors.receiver()
    assert rx.timeout_ns == 30_000_000 and rx.data_id == sensors.data_id
    values = {"YawRate": 0.01, "LatAccel": 0.3, "VehSpeed": 25.0, "SteerWheelReq": 0.001, "SampleTime": 0}
    statuses = [rx.check(sensors.encode(values, counter=i), i * 10_000_000) for i in range(3)]
    assert statuses == [E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK] and rx.valid
    with pytest.raises(InputError, match="not E2E protected"):
        CODECS[(0xB0, False)].receiver()


def test_contract_by_id():
    contract = Contract.from_database(DB)
    assert contract.by_id(0x1A1, False) is contract.command
    assert contract.by_id(0x1A1, True) is None
    assert contract.by_id(0x0B0, False) is None


@pytest.mark.parametrize("length", range(2, 9))
def test_table_crc_check_agrees_with_p1_crc(length):
    from canhil.codec import e2e
    from canhil.codec.messages import compile_function, crc_mismatch

    rnd = random.Random(length)
    for data_id in (0, 1, 2833, 0xFFFF):
        namespace = {}
        mismatch = compile_function(["def bad(data):", f"    return {crc_mismatch(data_id, length, namespace)}"],
                                    "bad", namespace)
        for _ in range(200):
            rest = bytes(rnd.randrange(256) for _ in range(length - 1))
            crc = e2e.p1_crc(data_id, rest)
            assert not mismatch(bytes([crc]) + rest)
            assert mismatch(bytes([crc ^ (1 << rnd.randrange(8))]) + rest)


_ODD_VALUE = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                       st.sampled_from(["1.5", "x", None, True]))


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_the_generated_encoder_gives_the_bytes_and_the_errors_of_the_checked_loop(data):
    contract = Contract.load()
    codec = data.draw(st.sampled_from([contract.sensors, contract.chassis, contract.command]))
    values = {}
    for spec, _, _ in codec._encoded:
        in_range = st.floats(min_value=spec.minimum, max_value=spec.maximum)
        if data.draw(st.integers(0, 9)):  # now and then a signal is missing
            values[spec.name] = data.draw(in_range if data.draw(st.integers(0, 3)) else _ODD_VALUE)
    counter = data.draw(st.one_of(st.none(), st.integers(0, 15)))
    clamp = data.draw(st.booleans())

    def outcome(encode):
        try:
            return encode(values, counter, clamp)
        except InputError as exc:
            return f"InputError: {exc}"

    generated = outcome(lambda v, c, k: codec.encode(v, counter=c, clamp=k))
    assert generated == outcome(codec._encode_checked)
