"""canhil.hil — test your own controller in canhil's loop.

A controller is any object with ``period_s`` and ``step(t_s, inputs) -> outputs`` (:class:`Controller`);
:func:`run` puts it in the controller ECU over the emulated bus in deterministic virtual time, and
:func:`run_realtime` on the wall clock. Both return a :class:`RunResult`: the metrics of ``canhil sim --json``,
the 1 ms series as numpy arrays, the trace, the tracking floor of the manoeuvre and a :class:`Verdict` of named
checks. An FMU runs as an :class:`FmuController`. What this module exports is the stable interface; the rest of
canhil may change.

>>> import canhil.hil as hil
>>> class Pi:
...     period_s = 0.01
...     def __init__(self):
...         self.integral = 0.0
...     def step(self, t_s, inputs):
...         error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
...         self.integral += error * self.period_s
...         return {"FyfDemand": -40_000.0 * error - 200_000.0 * self.integral}
>>> result = hil.run(Pi(), scenario="slc", bus="loaded")
>>> result.verdict.passed
True
"""

from __future__ import annotations

from canhil.ecu.dut import OUTPUTS
from canhil.hil.controller import Controller, load_controller
from canhil.hil.floor import Floor
from canhil.hil.fmu_controller import FmuController
from canhil.hil.junit import junit_xml, write_junit
from canhil.hil.reference import yaw_rate_reference
from canhil.hil.run import Fault, RunResult, run, run_realtime
from canhil.hil.verdict import Check, Verdict, judge

__all__ = [
    "OUTPUTS",
    "Check",
    "Controller",
    "Fault",
    "Floor",
    "FmuController",
    "RunResult",
    "Verdict",
    "judge",
    "junit_xml",
    "load_controller",
    "run",
    "run_realtime",
    "write_junit",
    "yaw_rate_reference",
]
