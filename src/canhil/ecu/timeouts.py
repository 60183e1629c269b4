"""How long each ECU's receiver waits for a fresh frame before it stops using the data: a few periods of the
frame it waits for, as AUTOSAR reception timeouts are usually set, and never less than the default for the
DBC's 10 ms periods (so the default runs stay what they were).

A fixed timeout shorter than the period the frames come at never sees fresh data: a controller fed every 40 ms
with a 30 ms limit never leaves INIT, and a vehicle commanded every 60 ms with a 50 ms limit drops the
controller between any two commands. Codesign and studies configure the ECUs with these for the periods they
analyse; ``canhil sim`` and ``run`` keep the defaults of the DBC's periods.
"""

from __future__ import annotations

TIMEOUT_PERIODS = 3
MIN_DATA_TIMEOUT_NS = 30_000_000  # the controller's limit on its sensor data (3 periods of 10 ms)
MIN_COMMAND_TIMEOUT_NS = 50_000_000  # the vehicle's limit on the controller's commands


def data_timeout_ns(sensor_period_ns: int) -> int:
    """The controller's staleness limit for sensor frames that come every ``sensor_period_ns``."""
    return max(MIN_DATA_TIMEOUT_NS, TIMEOUT_PERIODS * int(sensor_period_ns))


def command_timeout_ns(command_period_ns: int) -> int:
    """The vehicle's limit for commands that come every ``command_period_ns`` (then the driver steers)."""
    return max(MIN_COMMAND_TIMEOUT_NS, TIMEOUT_PERIODS * int(command_period_ns))
