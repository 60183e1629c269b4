"""The device under test: the user's controller object in the controller ECU, and what it did wrong.

A controller is any object with ``period_s`` (s) and ``step(t_s, inputs) -> outputs``, optionally ``u_max`` (N)
and ``reset()``. ``inputs`` maps the signal names of the frames the controller ECU receives (VDM_Sensors and
VDM_Chassis, without the E2E bookkeeping and ``SampleTime``) to the physical values of the newest valid frames;
the same values also under their roles' names (``yaw_rate``, ``speed`` ...: :data:`canhil.codec.roles.ROLES`)
and, on a network of the user's whose DBC names a signal otherwise, under the DBC's name in the DBC's unit.
``outputs`` maps ``FyfDemand`` (N) and optionally ``SteerAngleCmd`` (rad) to numbers (or their roles' names,
``front_force`` and ``steer_angle``). :class:`DutLaw` runs it as
the ECU's :class:`canhil.ecu.laws.Law`: the ECU clamps FyfDemand to ±u_max and steers with its inner force loop,
or with ``SteerAngleCmd`` clamped to the actuator's ±steer_max when the controller returns one.

A step that raises, takes longer than its period, or returns anything but those numbers is a fault: the ECU
sends ``CtrlStatus`` FAULT for that period, which the vehicle does not apply (it falls back to the driver's
steering, as for a dead controller), calls ``reset()`` and tries the next period again. :class:`FaultLog`
keeps each kind's count, first and last time, the first message and, for an exception, the user's traceback
without canhil's frames.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Callable, Mapping
from typing import Any

from canhil.clock import NS_PER_S
from canhil.codec.messages import COUNTER_SIGNAL, CRC_SIGNAL, Contract, MessageCodec
from canhil.codec.roles import ROLES
from canhil.control.inner import default_inner
from canhil.ecu.laws import LawFault
from canhil.errors import DutError, InputError
from canhil.vehicle.params import VehicleParams

OUTPUTS = ("FyfDemand", "SteerAngleCmd")  # what a controller may return; canhil sets the rest of LCC_Command
OUTPUT_ROLES = {"front_force": "FyfDemand", "steer_angle": "SteerAngleCmd"}  # the same by their roles' names
_INPUT_ROLES = {r.signal: r.key for r in ROLES if r.section in ("sensors", "chassis")}
NOT_INPUTS = (CRC_SIGNAL, COUNTER_SIGNAL, "SampleTime")  # canhil's bookkeeping: E2E, and the echoed sample
MIN_PERIOD_S, MAX_PERIOD_S = 1e-4, 10.0  # the range of the ECUs' --period
FAULT_KINDS = ("exception", "overrun", "wrong_type", "missing_output", "unknown_output", "non_finite")
_CANHIL_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep
_MISSING = object()


def controller_inputs(contract: Contract) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """canhil's names of the inputs a controller gets from VDM_Sensors and from VDM_Chassis (a network's sensor and
    chassis messages), in DBC order (``inputs`` holds them under their roles' and the DBC's names too)."""
    return tuple(tuple(s.name for s in codec.signals if s.name not in NOT_INPUTS) if codec is not None else ()
                 for codec in (contract.sensors, contract.chassis))


def _input_table(codec: MessageCodec | None) -> list[tuple[str, str, float]]:
    """(input name, canhil's signal it is read from, the factor from the input's unit to SI) of one message."""
    table = []
    for spec in codec.signals if codec is not None else ():
        if spec.name in NOT_INPUTS:
            continue
        table.append((spec.name, spec.name, 1.0))
        if spec.name in _INPUT_ROLES:
            table.append((_INPUT_ROLES[spec.name], spec.name, 1.0))
        dbc_name, factor, _ = codec.origin.get(spec.name, (spec.name, 1.0, ""))
        if dbc_name != spec.name:
            table.append((dbc_name, spec.name, factor))
    return table


def user_traceback(exc: BaseException) -> str:
    """The traceback of ``exc`` (and of its causes) with canhil's own frames left out: the user's code only."""
    import traceback  # here, not at the top: only a faulting controller needs it, canhil sim's start-up does not

    shown = traceback.TracebackException.from_exception(exc)
    todo, seen = [shown], set()
    while todo:
        te = todo.pop()
        if id(te) in seen:
            continue
        seen.add(id(te))
        te.stack = traceback.StackSummary.from_list([f for f in te.stack if not f.filename.startswith(_CANHIL_DIR)])
        todo += [t for t in (te.__cause__, te.__context__) if t is not None]
    return "".join(shown.format())


def describe_exception(exc: BaseException) -> str:
    """``ValueError: its message (file.py, line 12, in step)``: one line, at the user's innermost frame."""
    where = ""
    tb, place = exc.__traceback__, None
    while tb is not None:
        if not tb.tb_frame.f_code.co_filename.startswith(_CANHIL_DIR):
            place = tb
        tb = tb.tb_next
    if place is not None:
        code = place.tb_frame.f_code
        where = f" ({os.path.basename(code.co_filename)}, line {place.tb_lineno}, in {code.co_name})"
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}{': ' + text if text else ''}{where}"


def _attribute(obj: Any, name: str, what: str) -> Any:
    """``obj.name``, or _MISSING; a property that raises is the user's error, said in one line."""
    try:
        return getattr(obj, name, _MISSING)
    except Exception as exc:  # noqa: BLE001 - the user's code: any exception is theirs to see
        raise DutError(f"{what}: reading '{name}' raised {describe_exception(exc)}",
                       user_traceback=user_traceback(exc)) from None


class Dut:
    """The user's controller object, checked once: ``period_s``, a callable ``step``, and the optional ``u_max``
    and ``reset``. Without ``u_max`` the limit is the vehicle's front-force limit (``vehicle.u_max``)."""

    __slots__ = ("obj", "name", "period_s", "u_max", "u_max_source", "vehicle", "step", "reset")

    def __init__(self, obj: Any, *, name: str | None = None, vehicle: VehicleParams | None = None) -> None:
        self.obj = obj
        self.name = name or f"{type(obj).__module__}.{type(obj).__qualname__}"
        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        what = f"controller {self.name}"
        step = _attribute(obj, "step", what)
        if step is _MISSING or not callable(step):
            raise DutError(f"{what} has no step(t_s, inputs) method")
        self.step: Callable[[float, dict[str, float]], Any] = step
        period = _attribute(obj, "period_s", what)
        if period is _MISSING:
            raise DutError(f"{what} has no period_s (its task period in seconds)")
        if isinstance(period, bool) or not isinstance(period, numbers.Real) or not math.isfinite(period) \
                or not MIN_PERIOD_S <= period <= MAX_PERIOD_S:
            raise DutError(f"{what}: period_s must be a number of seconds from {MIN_PERIOD_S:g} to "
                           f"{MAX_PERIOD_S:g}, got {period!r}")
        self.period_s = float(period)
        u_max = _attribute(obj, "u_max", what)
        if u_max is _MISSING or u_max is None:
            self.u_max, self.u_max_source = self.vehicle.u_max, "vehicle"
        else:
            if isinstance(u_max, bool) or not isinstance(u_max, numbers.Real) or not math.isfinite(u_max) \
                    or not u_max > 0:
                raise DutError(f"{what}: u_max must be a positive number of newtons, got {u_max!r}")
            self.u_max, self.u_max_source = float(u_max), "controller"
        reset = _attribute(obj, "reset", what)
        if reset is not _MISSING and not callable(reset):
            raise DutError(f"{what}: reset must be a method, got {type(reset).__name__}")
        self.reset: Callable[[], Any] | None = None if reset is _MISSING else reset

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "period_s": self.period_s, "u_max_n": self.u_max,
                "u_max_source": self.u_max_source}


class FaultLog:
    """What a controller did wrong, by kind: count, first and last time (s), the first message and traceback."""

    __slots__ = ("kinds",)

    def __init__(self) -> None:
        self.kinds: dict[str, dict[str, Any]] = {}

    def add(self, kind: str, t_s: float, message: str, traceback: str | None = None) -> None:
        entry = self.kinds.get(kind)
        if entry is None:
            self.kinds[kind] = {"count": 1, "first_s": t_s, "last_s": t_s, "message": message,
                                "traceback": traceback}
        else:
            entry["count"] += 1
            entry["last_s"] = t_s

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {kind: dict(entry) for kind, entry in self.kinds.items()}


class DutLaw:
    """The user's controller as the ECU's law (see the module docstring); ``now`` is the ECU clock's, so that in
    real time a step that takes longer than ``period_ns`` is an overrun (in virtual time no step takes time)."""

    def __init__(self, dut: Dut, contract: Contract, now: Callable[[], int], period_ns: int) -> None:
        self.dut = dut
        self.name = dut.name
        self.u_max = dut.u_max
        demand = contract.command.by_name.get("FyfDemand")  # (a network's command may carry no force)
        if demand is not None and dut.u_max > demand.maximum:
            raise InputError(f"controller {dut.name}: u_max {dut.u_max:g} N is beyond what FyfDemand can carry "
                             f"({demand.maximum:g} N)")
        self.vehicle = dut.vehicle
        self.inner = default_inner(dut.vehicle.cf)
        self.needs_chassis = contract.chassis is not None  # the inputs hold both messages: both must be fresh
        # (input, canhil's signal) as read, and (input, signal, factor) in the DBC's own unit
        self._sensor_inputs, self._sensor_scaled = _split(_input_table(contract.sensors))
        self._chassis_inputs, self._chassis_scaled = _split(_input_table(contract.chassis))
        self._step = dut.step
        self._now = now
        self._period_ns = period_ns
        self.steps = 0
        self.faults = FaultLog()

    def reset(self) -> None:
        if self.dut.reset is None:
            return
        try:
            self.dut.reset()
        except Exception as exc:  # noqa: BLE001 - the user's code: any exception is theirs to see
            self._fail("exception", self._now(), f"reset() raised {describe_exception(exc)}", user_traceback(exc))

    def step(self, now_ns: int, dt_s: float, sensors: dict[str, float],
             chassis: dict[str, float] | None) -> tuple[float, float | None]:
        inputs = {name: sensors[signal] for name, signal in self._sensor_inputs}
        for name, signal, factor in self._sensor_scaled:
            inputs[name] = sensors[signal] / factor
        if chassis is not None:
            for name, signal in self._chassis_inputs:
                inputs[name] = chassis[signal]
            for name, signal, factor in self._chassis_scaled:
                inputs[name] = chassis[signal] / factor
        self.steps += 1
        began = self._now()
        try:
            out = self._step(now_ns / NS_PER_S, inputs)
        except Exception as exc:  # noqa: BLE001 - the user's code: any exception is theirs to see
            self._fail("exception", now_ns, f"step() raised {describe_exception(exc)}", user_traceback(exc))
        took = self._now() - began
        if took > self._period_ns:
            self._fail("overrun", now_ns, f"step() took {took / 1e6:.3g} ms, longer than its period of "
                                          f"{self._period_ns / 1e6:.3g} ms (its command was not sent)")
        if not isinstance(out, Mapping):
            self._fail("wrong_type", now_ns, f"step() returned {type(out).__name__}, not a mapping of command "
                                             "signals to numbers such as {'FyfDemand': 0.0}")
        fyf = steer = _MISSING
        for name, value in out.items():
            name = OUTPUT_ROLES.get(name, name)
            if name == "FyfDemand":
                fyf = value
            elif name == "SteerAngleCmd":
                steer = value
            else:
                self._fail("unknown_output", now_ns, _unknown_output(name))
        if fyf is _MISSING:
            self._fail("missing_output", now_ns, "step() returned no 'FyfDemand' (the front lateral force demand, "
                                                 "N); it may add 'SteerAngleCmd' (rad) to steer itself")
        fyf = self._number("FyfDemand", fyf, now_ns)
        return fyf, None if steer is _MISSING else self._number("SteerAngleCmd", steer, now_ns)

    def _number(self, name: str, value: Any, now_ns: int) -> float:
        if type(value) is not float:
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                self._fail("wrong_type", now_ns, f"step() returned {name} = {_short(value)} "
                                                 f"({type(value).__name__}), not a number")
            value = float(value)
        if not math.isfinite(value):
            self._fail("non_finite", now_ns, f"step() returned {name} = {value!r}")
        return value

    def _fail(self, kind: str, now_ns: int, message: str, traceback: str | None = None) -> None:
        self.faults.add(kind, now_ns / NS_PER_S, message, traceback)
        raise LawFault(message)

    def summary(self) -> dict[str, Any]:
        return {"dut": {**self.dut.to_dict(), "steps": self.steps, "faults": self.faults.to_dict()}}


def _split(table: list[tuple[str, str, float]]) -> tuple[list[tuple[str, str]], list[tuple[str, str, float]]]:
    """The inputs read as they are, and those converted to the DBC's unit."""
    return [(n, s) for n, s, f in table if f == 1.0], [(n, s, f) for n, s, f in table if f != 1.0]


def _unknown_output(name: object) -> str:
    known = " and optionally ".join(f"'{n}'" for n in OUTPUTS)
    text = f"step() returned an unknown signal {_short(name)} (a controller returns {known}"
    if name in ("CtrlStatus", "EchoSampleTime", CRC_SIGNAL, COUNTER_SIGNAL):
        return text + f"; canhil sets {name} itself)"
    if isinstance(name, str):
        import difflib  # here, not at the top: only a faulting controller needs it

        close = difflib.get_close_matches(name, OUTPUTS, n=1, cutoff=0.6)
        if close:
            return text + f"; did you mean '{close[0]}'?)"
    return text + ")"


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
