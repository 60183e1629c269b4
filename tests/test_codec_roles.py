"""Network maps: the packaged network as its own map, a foreign network's roles decoded and encoded in SI units
as cantools reads the DBC, and every bad map a one-line error naming the map's file, line and key."""

from __future__ import annotations

import math
import random
import re

import cantools
import pytest

from canhil.codec import Contract, CtrlStatus, E2EState, E2EStatus, load_database
from canhil.codec.e2e import p1_crc
from canhil.codec.network import open_network
from canhil.codec.roles import ROLES, UNITS, default_map_path, key_lines, load_map, unit_factor
from canhil.errors import FileAccessError, ParseError
from foreign_networks import PACKAGED_DBC, foreign

DEG = math.pi / 180
# role -> (message key, canhil's signal, the foreign DBC's signal, factor from its unit to SI)
FOREIGN_ROLES = {
    "sensors.yaw_rate": ("sensors", "YawRate", "YawRateDeg", DEG),
    "sensors.speed": ("sensors", "VehSpeed", "VehicleSpeedKmh", 1 / 3.6),
    "sensors.steer_request": ("sensors", "SteerWheelReq", "SteerRequestDeg", DEG),
    "sensors.lat_accel": ("sensors", "LatAccel", "LatAccelG", 9.80665),
    "chassis.front_force": ("chassis", "FyfActual", "FrontForceKn", 1000.0),
    "chassis.lat_velocity": ("chassis", "LatVelocity", "LatVelocityKmh", 1 / 3.6),
    "chassis.steer_angle": ("chassis", "SteerAngleActual", "WheelAngleDeg", DEG),
    "command.steer_angle": ("command", "SteerAngleCmd", "WheelAngleReqDeg", DEG),
    "command.front_force": ("command", "FyfDemand", "ForceReqKn", 1000.0),
}


@pytest.fixture(scope="module")
def network(tmp_path_factory):
    path = foreign(tmp_path_factory.mktemp("foreign"))
    loop = open_network(path)
    return path, loop.contract, cantools.database.load_file(path.with_suffix(".dbc"))


# -- the packaged network ------------------------------------------------------------------------------------
def test_the_packaged_map_gives_the_packaged_dbcs_codecs_as_they_are():
    contract = Contract.load()
    db = load_database()
    assert contract.roles.packaged and contract.roles.dbc == PACKAGED_DBC.resolve()
    assert contract.echo and contract.status and contract.sample_time_wrap_ms == 256
    for codec, data_id in ((contract.sensors, 2833), (contract.chassis, 2834), (contract.command, 3105)):
        assert codec.data_id == data_id and not codec.origin and not codec.fixed and not codec.constants
        assert not codec.decode_tables and [s.name for s in codec.signals] == \
            [s.name for s in db.get_message_by_name(codec.name).signals]
        rnd = random.Random(codec.frame_id)
        for _ in range(100):
            data = bytes(rnd.randrange(256) for _ in range(8))
            assert codec.decode(data, check=False) == codec.message.decode(data, decode_choices=False)
    assert default_map_path() == PACKAGED_DBC.with_suffix(".toml")


def test_every_role_of_the_table_is_in_the_packaged_map():
    text = default_map_path().read_text()
    lines = key_lines(text)
    assert {f"{r.section}.{r.key}" for r in ROLES} <= set(lines)


# -- a foreign network ---------------------------------------------------------------------------------------
def test_a_foreign_networks_roles_decode_in_si_what_cantools_decodes_in_the_dbcs_units(network):
    _, contract, db = network
    codecs = {"sensors": contract.sensors, "chassis": contract.chassis, "command": contract.command}
    rnd = random.Random(7)
    for section, codec in codecs.items():
        dbc_message = db.get_message_by_name(codec.name)
        roles = {k: v for k, v in FOREIGN_ROLES.items() if v[0] == section}
        for _ in range(200):
            data = bytes(rnd.randrange(256) for _ in range(8))
            ours, theirs = codec.decode(data), dbc_message.decode(data, decode_choices=False)
            for canhil, dbc_name, factor in (v[1:] for v in roles.values()):
                assert ours[canhil] == pytest.approx(theirs[dbc_name] * factor, rel=1e-12, abs=1e-12)
    assert contract.sensors.decode(bytes(8))["SampleTime"] == 0  # the roles the network lacks
    decoded = contract.command.decode(bytes(8))
    assert decoded["CtrlStatus"] == CtrlStatus.ACTIVE and decoded["EchoSampleTime"] is None
    assert not contract.echo and not contract.status
    assert contract.sensors.by_name["YawRate"].unit == "rad/s"


def test_a_foreign_networks_roles_encode_what_cantools_encodes_from_the_dbcs_units(network):
    _, contract, db = network
    rnd = random.Random(11)
    for codec in contract.codecs:
        dbc_message = db.get_message_by_name(codec.name)
        for _ in range(100):
            ours, theirs = {}, {s.name: 0 for s in dbc_message.signals}
            for spec in codec.signals:
                dbc_name, factor, _ = codec.origin[spec.name]
                raw = rnd.randrange(*spec.raw_bounds())
                theirs[dbc_name] = raw * dbc_message.get_signal_by_name(dbc_name).scale
                ours[spec.name] = theirs[dbc_name] * factor
            ours["CtrlStatus"] = CtrlStatus.ACTIVE.value  # what the ECUs always give; the network has none
            assert codec.encode(ours, counter=3) == dbc_message.encode(theirs, scaling=True)
    # a signal that plays no role (SensorQualifier) is sent as 0
    assert [s.name for s in contract.sensors.fixed] == ["SensorQualifier"]


@pytest.mark.parametrize(("quantity", "unit", "si"), [
    ("angular_rate", "rad/s", 1.0), ("angular_rate", "deg/s", DEG), ("angular_rate", "°/s", DEG),
    ("angular_rate", " Deg/S ", DEG), ("speed", "m/s", 1.0), ("speed", "km/h", 1 / 3.6), ("speed", "kph", 1 / 3.6),
    ("speed", "mph", 0.44704), ("acceleration", "m/s²", 1.0), ("acceleration", "m/s^2", 1.0),
    ("acceleration", "g", 9.80665), ("angle", "rad", 1.0), ("angle", "deg", DEG), ("angle", "°", DEG),
    ("force", "N", 1.0), ("force", "kN", 1000.0), ("time", "ms", 1.0), ("time", "s", 1000.0),
])
def test_a_unit_as_a_dbc_writes_it_converts_to_si(quantity, unit, si):
    assert unit_factor(quantity, unit) == si
    assert UNITS[quantity][0] in ("rad/s", "m/s", "m/s^2", "rad", "N", "ms")


def test_units_of_another_quantity_are_unknown():
    assert unit_factor("angle", "deg/s") is None and unit_factor("force", "N/m") is None
    assert unit_factor("speed", "rad/s") is None


def command_of(folder, signals: str, roles: str):
    """The command codec of a small network: a command message of these signals, mapped by these lines."""
    (folder / "n.dbc").write_text(_dbc(f"BO_ 417 Cmd: 8 LCC\n{signals}"))
    (folder / "n.toml").write_text(_map("n.dbc", roles))
    return open_network(folder / "n.toml").contract


def test_a_status_the_network_numbers_its_own_way_translates_both_ways(tmp_path):
    contract = command_of(tmp_path, ' SG_ Angle : 0|16@1- (0.001,0) [-32|32] "deg" VDM\n'
                                    ' SG_ State : 16|4@1+ (1,0) [0|15] "" VDM\n',
                          'steer_angle = "Angle"\nstatus = { signal = "State", active = 5, saturated = 6, '
                          'fallback = 9 }\n')
    command = contract.command
    assert contract.status
    for state, raw in ((CtrlStatus.ACTIVE, 5), (CtrlStatus.SATURATED, 6), (CtrlStatus.FALLBACK, 9),
                       (CtrlStatus.INIT, 9), (CtrlStatus.FAULT, 9)):  # INIT, FAULT: sent as FALLBACK
        data = command.encode({"SteerAngleCmd": 0.0, "CtrlStatus": state.value})
        assert data[2] & 0x0F == raw
    assert command.decode(bytes([0, 0, 5, 0, 0, 0, 0, 0]))["CtrlStatus"] == CtrlStatus.ACTIVE
    assert command.decode(bytes([0, 0, 9, 0, 0, 0, 0, 0]))["CtrlStatus"] == CtrlStatus.FALLBACK
    unknown = command.decode(bytes([0, 0, 1, 0, 0, 0, 0, 0]))["CtrlStatus"]
    assert CtrlStatus.of(unknown) is None  # a raw value the network does not name is no state: never applied


def test_e2e_profile_1_under_the_networks_own_names_and_data_id(tmp_path):
    command = command_of(tmp_path, ' SG_ Chk : 0|8@1+ (1,0) [0|255] "" VDM\n SG_ Ctr : 8|4@1+ (1,0) [0|14] "" VDM\n'
                                   ' SG_ Angle : 16|16@1- (0.001,0) [-32|32] "deg" VDM\n',
                         'e2e = "P01"\ndata_id = 777\ncrc = "Chk"\ncounter = "Ctr"\nsteer_angle = "Angle"\n').command
    tx, rx = command.sender(), command.receiver(timeout_ns=10**9)
    frames = [command.encode({"SteerAngleCmd": 0.01}, counter=tx.next_counter()) for _ in range(3)]
    assert frames[1][0] == p1_crc(777, frames[1][1:]) and frames[1][1] & 0x0F == 1
    assert [rx.check(f, i) for i, f in enumerate(frames)] == [E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK]
    assert rx.valid and command.verify(bytes([frames[2][0] ^ 1]) + frames[2][1:]) is E2EStatus.WRONG_CRC


def test_an_unprotected_message_is_checked_for_length_and_timeouts_only(network):
    _, contract, _ = network
    rx = contract.sensors.receiver(timeout_ns=30_000_000)
    frame = contract.sensors.encode({"YawRate": 0.01, "VehSpeed": 30.0, "SteerWheelReq": 0.0, "LatAccel": 0.0},
                                    counter=contract.sensors.sender().next_counter())
    assert rx.state is E2EState.NODATA
    assert rx.check(frame, 0) is E2EStatus.OK and rx.valid  # usable from the first frame: nothing to wait for
    assert rx.check(frame, 10_000_000) is E2EStatus.OK and rx.valid  # a repeat cannot be told from new data
    assert rx.check(frame[:7], 20_000_000) is E2EStatus.WRONG_LENGTH and not rx.valid
    assert rx.poll_timeout(51_000_000) and rx.state is E2EState.INVALID and not rx.valid
    assert rx.check(frame, 60_000_000) is E2EStatus.OK and rx.valid


def test_key_lines_finds_tables_keys_and_inline_tables():
    text = 'dbc = "a.dbc"\n\n[sensors]\nmessage = "M"\nspeed = { signal = "V", unit = "km/h" }\n' \
           '[restbus.period_ms]\nABS = 20\n'
    lines = key_lines(text)
    assert lines["dbc"] == 1 and lines["sensors"] == 3 and lines["sensors.message"] == 4
    assert lines["sensors.speed"] == lines["sensors.speed.unit"] == 5 and lines["restbus.period_ms.ABS"] == 7


# -- bad maps ------------------------------------------------------------------------------------------------
def _dbc(messages: str) -> str:
    return f'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: VDM LCC\n\n{messages}\n' \
           'BO_ 416 Sens: 8 VDM\n SG_ Yaw : 0|16@1- (0.01,0) [-327|327] "deg/s" LCC\n' \
           ' SG_ Spd : 16|12@1+ (0.1,0) [0|409] "km/h" LCC\n SG_ Req : 28|12@1- (0.01,0) [-20|20] "deg" LCC\n' \
           ' SG_ Odd : 40|8@1- (0.1,0) [-12|12] "furlong/s" LCC\n SG_ Bare : 48|8@1- (0.1,0) [-12|12] "" LCC\n'


def _map(dbc: str, command: str, sensors: str = 'yaw_rate = "Yaw"\nspeed = "Spd"\nsteer_request = "Req"\n',
         extra: str = "") -> str:
    return f'dbc = "{dbc}"\n\n[sensors]\nmessage = "Sens"\n{sensors}\n[command]\nmessage = "Cmd"\n{command}{extra}'


GOOD_COMMAND = 'BO_ 417 Cmd: 8 LCC\n SG_ Angle : 0|16@1- (0.001,0) [-32|32] "deg" VDM\n' \
               ' SG_ State : 16|4@1+ (1,0) [0|15] "" VDM\n'

# case -> (the [command] table's lines, a variant of the map, the text on the line the error names, the error)
BAD_MAPS = {
    "unknown top key": ("", 'dbc = "x.dbc"\nbogus = 1\n', "bogus", "bogus: unknown key"),
    "unknown section key": ('steer_angle = "Angle"\nwhat = 1\n', None, "what", "command.what: unknown key"),
    "unknown key of a role": ('steer_angle = { signal = "Angle", scale = 2 }\n', None, "scale",
                              "command.steer_angle.scale: unknown key"),
    "missing message": ('steer_angle = "Angle"\n', "message", "Nope", "command.message: lacks message 'Nope' (x.dbc)"),
    "missing signal": ('steer_angle = "Angel"\n', None, "Angel",
                       "command.steer_angle: message 'Cmd' lacks signal 'Angel' (x.dbc)"),
    "two roles on one signal": ('steer_angle = "Angle"\n', "speed-on-yaw", 'speed = "Yaw"',
                                "sensors.speed: signal 'Yaw' plays sensors.yaw_rate already"),
    "unknown unit in the DBC": ('steer_angle = "Angle"\n', "odd", "Odd", "sensors.steer_request: signal 'Odd' has "
                                "unit 'furlong/s', not one of the driver's front road-wheel steering request's"),
    "no unit in the DBC": ('steer_angle = "Angle"\n', "bare", "Bare", "sensors.steer_request: signal 'Bare' has no "
                           "unit in the DBC: give it in the map, steer_request = { signal = \"Bare\", unit = "
                           "\"rad\" }"),
    "unknown unit in the map": ('steer_angle = { signal = "Angle", unit = "furlong" }\n', None, "furlong",
                                "command.steer_angle.unit: unknown unit 'furlong'"),
    "bad e2e": ('e2e = "P02"\nsteer_angle = "Angle"\n', None, "P02", "command.e2e: must be \"P01\" or \"none\""),
    "P01 without a data id": ('e2e = "P01"\nsteer_angle = "Angle"\n', None, "P01",
                              "command.e2e: message 'Cmd' has no E2E_DataID attribute: give its data_id"),
    "data id out of range": ('e2e = "P01"\ndata_id = 70000\nsteer_angle = "Angle"\n', None, "70000",
                             "command.data_id: must be an E2E Data ID 0..65535"),
    "status without a value table": ('steer_angle = "Angle"\nstatus = "State"\n', None, "status",
                                     "command.status: signal 'State' has no value table naming ACTIVE, SATURATED, "
                                     "FALLBACK"),
    "status table lacking a state": ('steer_angle = "Angle"\nstatus = { signal = "State", active = 1 }\n', None,
                                     "status", "command.status: needs the raw value meaning saturated"),
    "fractional period": ('steer_angle = "Angle"\nperiod_ms = 2.5\n', None, "2.5",
                          "command.period_ms: must be a whole number of ms"),
    "echo without a sample time": ('steer_angle = "Angle"\necho = "Angle"\n', None, "echo",
                                   "command.echo: an echo needs the sample time it echoes"),
    "no outputs": ('', None, "[command]", "command: the command needs steer_angle or front_force"),
    "no yaw rate": ('steer_angle = "Angle"\n', "no-yaw", "[sensors]", "sensors: no yaw_rate"),
    "no command table": ("", 'dbc = "x.dbc"\n[sensors]\nmessage = "Sens"\nyaw_rate = "Yaw"\nspeed = "Spd"\n'
                             'steer_request = "Req"\n', None,
                         "command: the map needs a [command]"),
    "restbus period of an unknown message": ('steer_angle = "Angle"\n', "restbus", "Nope",
                                             "restbus.period_ms.Nope: lacks message 'Nope' (x.dbc)"),
    "restbus period of a control message": ('steer_angle = "Angle"\n', "restbus-control", "Cmd = 20",
                                            "restbus.period_ms.Cmd: 'Cmd' is the command message: give its period "
                                            "as command.period_ms"),
    "a message in two tables": ('steer_angle = "Angle"\n', "twice", 'message = "Sens"', "command.message: "
                                "message 'Sens' is the sensors message already"),
    "not TOML": ("", 'dbc = "x.dbc\n', None, "not valid TOML: "),
}


@pytest.mark.parametrize("case", list(BAD_MAPS))
def test_a_bad_map_is_one_error_naming_the_file_line_and_key(case, tmp_path):
    command, variant, marker, message = BAD_MAPS[case]
    (tmp_path / "x.dbc").write_text(_dbc(GOOD_COMMAND))
    sensors = 'yaw_rate = "Yaw"\nspeed = "Spd"\nsteer_request = "Req"\n'
    text = _map("x.dbc", command, sensors)
    if variant == "message":
        text = text.replace('message = "Cmd"', 'message = "Nope"')
    elif variant == "speed-on-yaw":
        text = text.replace('speed = "Spd"', 'speed = "Yaw"')
    elif variant == "odd":
        text = text.replace('steer_request = "Req"', 'steer_request = "Odd"')
    elif variant == "bare":
        text = text.replace('steer_request = "Req"', 'steer_request = "Bare"')
    elif variant == "no-yaw":
        text = text.replace('yaw_rate = "Yaw"\n', "")
    elif variant == "restbus":
        text += '\n[restbus]\nperiod_ms = { Nope = 20 }\n'
    elif variant == "restbus-control":
        text += '\n[restbus]\nperiod_ms = { Cmd = 20 }\n'
    elif variant == "twice":
        text = text.replace('message = "Cmd"', 'message = "Sens"')
    elif variant is not None:
        text = variant
    path = tmp_path / "net.toml"
    path.write_text(text)
    line = None if marker is None else text[:text.rindex(marker)].count("\n") + 1
    with pytest.raises(ParseError) as caught:
        open_network(path)
    error = str(caught.value)
    assert "\n" not in error and error.startswith(f"{path}:{line}: " if line else f"{path}: ")
    assert message in error, error


def test_an_explicit_unit_in_the_map_stands_for_a_dbc_without_one(tmp_path):
    (tmp_path / "x.dbc").write_text(_dbc(GOOD_COMMAND))
    path = tmp_path / "net.toml"
    path.write_text(_map("x.dbc", 'steer_angle = "Angle"\n',
                         'yaw_rate = "Yaw"\nspeed = "Spd"\nsteer_request = { signal = "Bare", unit = "deg" }\n'))
    spec = open_network(path).contract.sensors.by_name["SteerWheelReq"]
    assert spec.scale == pytest.approx(0.1 * DEG) and spec.unit == "rad"


def test_a_float_signal_in_a_mapped_control_message_is_refused(tmp_path):
    (tmp_path / "x.dbc").write_text(_dbc('BO_ 417 Cmd: 8 LCC\n SG_ Angle : 0|32@1- (1,0) [-32|32] "deg" VDM\n'
                                         '\nSIG_VALTYPE_ 417 Angle : 1;\n'))
    path = tmp_path / "net.toml"
    path.write_text(_map("x.dbc", 'steer_angle = "Angle"\n'))
    with pytest.raises(ParseError, match=r"command\.message: message 'Cmd' has float or multiplexed signals"):
        open_network(path)


def test_the_packaged_maps_errors_name_the_dbc_the_user_gave(tmp_path):
    bad = tmp_path / "mine.dbc"
    bad.write_text(PACKAGED_DBC.read_text().replace(" SG_ YawRate : ", " SG_ Yaw : "))
    with pytest.raises(ParseError, match=re.escape(f"{bad}: message 'VDM_Sensors' lacks signal 'YawRate'")):
        Contract.load(bad)


def test_a_missing_map_or_its_missing_dbc_is_a_one_line_error(tmp_path):
    with pytest.raises(FileAccessError, match="network map .*nope.toml does not exist"):
        load_map(tmp_path / "nope.toml")
    path = tmp_path / "net.toml"
    path.write_text(_map("gone.dbc", 'steer_angle = "Angle"\n'))
    with pytest.raises(FileAccessError, match="DBC file .*gone.dbc does not exist"):
        open_network(path)
