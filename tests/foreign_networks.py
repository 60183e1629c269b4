"""Networks that are not canhil's, written for the tests: a DBC and its network map in a folder.

``foreign``: the packaged network with every control message and signal renamed, in other units (deg/s, km/h,
deg, g, kN) and coarser or finer steps, with no E2E, no echo, no sample time and no status; the restbus as it is.
``opendbc``: a public car DBC (opendbc's Toyota Prius 2010 powertrain bus, which gives no cycle times: the map
gives them) with the same three control messages added, as a supplier adds its ECU's messages to a car's bus.
"""

from __future__ import annotations

import gzip
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGED_DBC = REPO / "dbc" / "canhil.dbc"
PRIUS = REPO / "tests" / "data" / "corpus" / "opendbc" / "toyota_prius_2010_pt.dbc.gz"

# The three control messages of a foreign network, at the packaged network's identifiers (so that they arbitrate
# as canhil's do); {sender} and {receiver} are node names.
CONTROL_MESSAGES = '''
BO_ 416 YawSensorCluster: 8 {sender}
 SG_ YawRateDeg : 0|16@1- (0.01,0) [-327.68|327.67] "deg/s" {receiver}
 SG_ VehicleSpeedKmh : 16|12@1+ (0.1,0) [0|409.5] "km/h" {receiver}
 SG_ SteerRequestDeg : 28|12@1- (0.01,0) [-20.48|20.47] "deg" {receiver}
 SG_ LatAccelG : 40|8@1- (0.01,0) [-1.28|1.27] "g" {receiver}
 SG_ SensorQualifier : 48|2@1+ (1,0) [0|3] "" {receiver}

BO_ 417 SteerCommand: 8 {receiver}
 SG_ WheelAngleReqDeg : 0|16@1- (0.001,0) [-32.768|32.767] "deg" {sender}
 SG_ ForceReqKn : 16|16@1- (0.001,0) [-32.768|32.767] "kN" {sender}

BO_ 418 ChassisState: 8 {sender}
 SG_ FrontForceKn : 0|16@1- (0.001,0) [-32.768|32.767] "kN" {receiver}
 SG_ LatVelocityKmh : 16|16@1- (0.01,0) [-327.68|327.67] "km/h" {receiver}
 SG_ WheelAngleDeg : 32|16@1- (0.001,0) [-32.768|32.767] "deg" {receiver}
'''

MAP = '''dbc = "{dbc}"

[sensors]
message = "YawSensorCluster"
e2e = "none"
yaw_rate = "YawRateDeg"
speed = "VehicleSpeedKmh"
steer_request = "SteerRequestDeg"
lat_accel = "LatAccelG"
{sensor_period}
[chassis]
message = "ChassisState"
e2e = "none"
front_force = "FrontForceKn"
lat_velocity = "LatVelocityKmh"
steer_angle = "WheelAngleDeg"
{chassis_period}
[command]
message = "SteerCommand"
e2e = "none"
{command_roles}{command_period}{restbus}'''
BOTH_OUTPUTS = 'steer_angle = "WheelAngleReqDeg"\nfront_force = "ForceReqKn"\n'


def foreign(folder: Path, *, command: str | None = None) -> Path:
    """The packaged network renamed (see the module); its map's path. ``command``: other lines for the map's
    [command] table than its steer_angle and front_force (e.g. only one of them)."""
    text = PACKAGED_DBC.read_text(encoding="cp1252")
    kept, skip = [], False
    for line in text.splitlines():
        if line.startswith("BO_ "):
            skip = line.split()[1] in ("416", "417", "418")
        elif not line.startswith(" SG_"):
            skip = False
        if skip or re.match(r'(CM_ (SG_|BO_) |BA_ "\w+" BO_ |VAL_ )(416|417|418)\b', line):
            continue
        kept.append(line)
    text = "\n".join(kept) + "\n"
    at = text.index("\nBO_ 544 ")
    text = text[:at] + CONTROL_MESSAGES.format(sender="VDM", receiver="LCC") + text[at:]
    periods = "".join(f'BA_ "GenMsgCycleTime" BO_ {i} 10;\n' for i in (416, 417, 418))
    text = text.replace('BA_ "GenMsgCycleTime" BO_ 544 20;', periods + 'BA_ "GenMsgCycleTime" BO_ 544 20;')
    (folder / "foreign.dbc").write_text(text, encoding="cp1252")
    roles = MAP.format(dbc="foreign.dbc", sensor_period="", chassis_period="", command_period="", restbus="",
                       command_roles=BOTH_OUTPUTS if command is None else command)
    path = folder / "foreign.toml"
    path.write_text(roles, encoding="utf-8")
    return path


def opendbc(folder: Path, *, restbus_period_ms: int = 20) -> Path:
    """opendbc's Toyota Prius powertrain bus with the foreign control messages added (see the module); every
    message of the car without a cycle time (all of them) at ``restbus_period_ms``; its map's path."""
    text = gzip.decompress(PRIUS.read_bytes()).decode("cp1252")
    at = text.index("\nBO_ 36 ")
    text = text[:at] + "\n" + CONTROL_MESSAGES.format(sender="XXX", receiver="XXX") + text[at:]
    (folder / "prius.dbc").write_text(text, encoding="cp1252")
    path = folder / "prius.toml"
    path.write_text(MAP.format(dbc="prius.dbc", sensor_period="period_ms = 10\n",
                               chassis_period="period_ms = 10\n", command_period="period_ms = 10\n",
                               command_roles=BOTH_OUTPUTS,
                               restbus=f"\n[restbus]\ndefault_period_ms = {restbus_period_ms}\n"), encoding="utf-8")
    return path
