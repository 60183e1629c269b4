"""The analytical worst-case loop delay of a bus preset and the ECUs' task periods.

The loop delay is what the vehicle ECU measures: from the sampling instant of a sensor frame (``VDM_Sensors``)
to the end of the command frame (``LCC_Command``) that echoes its ``SampleTime`` (the moment the command takes
effect), or on a network without echo that of the newest sensor frame delivered before the command was sent
(the sample the controller used, if it uses the newest: the same bound holds). Its parts:

* **sensor** — the sensor frame is queued at the sampling instant and reaches the controller within its
  worst-case response time R_s (revised Davis et al. 2007 analysis, :mod:`canhil.bus.rta`).
* **task** — a periodic controller (period Tc, not synchronised to the sampling) always uses the newest sensor
  values it has. The sample k it uses at its task instant t_c is the newest that had arrived, so sample k + 1
  had not: t_c < t_k + Ts + R_s. The age of the data at the task is therefore below Ts + R_s, whatever Tc is
  (with Ts = Tc, the default, this is the "just missed it, waited one period" case; with Tc < Ts the same
  sample is re-used by several tasks, which a bound of R_s + Tc would miss). So the task term is Ts. An
  event-triggered controller computes on the frame's arrival: no task term.
* **command** — the command frame is queued at the task instant and ends within its response time R_c. In
  event-triggered mode its queuing instants follow the sensor arrivals, so it is analysed with a queuing
  jitter of R_s (the arrival is R_s after the nominal instant at most) and its R_c, counted from the nominal
  instant, already covers that: the total is then R_c alone, not R_s + R_c.
* **granularity** — the emulation queues each frame at the next whole bit time: up to one bit per frame.

The frames on the bus are the ones the preset puts there: the control messages always, the restbus (every
other periodic DBC message, or only those of ``restbus_nodes``) only when ``preset.restbus``, with the preset's
release jitter. The analysis assumes no error frames, so with ``bit_error_rate > 0`` the bound can be exceeded
and :meth:`DelayBudget.describe` says so.

Not in the total (reported as ``hold_s``): a command stays in effect until the next one, up to one command
period plus its response-time spread (bounded by R_c) later. Read as a sampled-data loop, the delay the plant sees
grows along that hold (on average by about half of it).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import TYPE_CHECKING, Any, NamedTuple

from canhil.bus.presets import BusPreset
from canhil.bus.rta import MessageSpec, RtaReport, analyze, exact
from canhil.bus.session import restbus_for_preset
from canhil.bus.units import BitTiming
from canhil.cache import cached, source_digest
from canhil.codec.messages import Contract, MessageCodec

if TYPE_CHECKING:
    from cantools.database import Database

DEFAULT_PERIOD_S = Fraction(1, 100)  # a control message without GenMsgCycleTime runs at 10 ms, as the ECUs do


class DelayBudget(NamedTuple):
    """The worst-case loop delay and its parts, in seconds (``math.inf`` when the bus is overloaded)."""

    preset: str
    bitrate: int
    sensor_period_s: float
    controller_period_s: float
    event_triggered: bool
    sensor_wcrt_s: float
    task_wait_s: float
    command_wcrt_s: float
    granularity_s: float
    total_s: float
    hold_s: float
    utilization: float
    messages: int
    schedulable: bool
    assumes_no_errors: bool  # False when the preset injects bit errors: the bound then does not hold

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.total_s)

    def exceeds(self, tau_s: float) -> bool:
        """True when the bus can make the loop delay longer than ``tau_s`` (e.g. the design's τ̄)."""
        return not self.total_s <= tau_s

    def describe(self) -> str:
        """One line: the total and how it is made up."""
        where = f"bus {self.preset} ({self.bitrate // 1000} kbit/s, {self.messages} messages, " \
                f"load {100 * self.utilization:.1f} % worst case)"
        if not self.bounded:
            return f"worst-case loop delay unbounded: {where} is overloaded"
        if self.event_triggered:
            parts = f"command {_ms(self.command_wcrt_s)} with the sensor response as jitter " \
                    f"(sensor {_ms(self.sensor_wcrt_s)})"
        else:
            parts = f"sensor {_ms(self.sensor_wcrt_s)} + sampling {_ms(self.task_wait_s)} + " \
                    f"command {_ms(self.command_wcrt_s)}"
        note = "" if self.assumes_no_errors else "; not a bound: the preset injects bit errors"
        return f"worst-case loop delay {_ms(self.total_s)} = {parts} + {_ms(self.granularity_s)} " \
               f"bit rounding, {where}{note}"

    def warning(self, tau_s: float) -> str | None:
        """A one-line warning when the bus can exceed the delay ``tau_s`` the controller was designed for."""
        if not self.exceeds(tau_s) and self.assumes_no_errors:
            return None
        if not self.exceeds(tau_s):
            return f"bus {self.preset} injects bit errors: the loop delay is not bounded by the analysis"
        total = "an unbounded" if not self.bounded else f"up to {_ms(self.total_s)} of"
        return f"bus {self.preset} can cause {total} loop delay, more than the controller's design " \
               f"tau_max = {_ms(tau_s)}"

    def to_dict(self) -> dict[str, Any]:
        out = self._asdict()
        return {k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in out.items()}


def _ms(seconds: float) -> str:
    return "inf" if math.isinf(seconds) else f"{1e3 * seconds:.3f} ms"


def _period(codec: MessageCodec, override_s: float | None) -> Fraction:
    if override_s is not None:
        return exact(override_s, f"{codec.name} period")
    return Fraction(codec.cycle_time_ms, 1000) if codec.cycle_time_ms else DEFAULT_PERIOD_S


def _restbus_specs(db: Database, contract: Contract, preset: BusPreset) -> list[MessageSpec]:
    """The periodic messages the vehicle ECU's restbus plays for this preset (none without a restbus)."""
    timing = BitTiming(preset.bitrate)
    restbus = restbus_for_preset(db, preset, timing, messages_excluded=contract.names)  # the vehicle's selection
    if restbus is None:
        return []
    bit = timing.bit_s
    return [MessageSpec(m.name, m.can_id, m.extended, m.dlc, m.period * bit, jitter_s=m.jitter * bit)
            for m in restbus.messages]


def _control_spec(codec: MessageCodec, period: Fraction, jitter: Fraction = Fraction(0),
                  fd_bytes: int | None = None) -> MessageSpec:
    if fd_bytes is not None:
        return MessageSpec(codec.name, codec.frame_id, codec.extended, fd_bytes, period, jitter_s=jitter, fd=True)
    return MessageSpec(codec.name, codec.frame_id, codec.extended, codec.length, period, jitter_s=jitter)


def loop_message_specs(db: Database, contract: Contract, preset: BusPreset, *, sensor_period_s: float | None,
                       controller_period_s: float | None, event_triggered: bool, secured_bytes: int | None = None,
                       extra: tuple[MessageSpec, ...] = ()) -> list[MessageSpec]:
    """Every periodic message on the bus of ``preset`` as the analysis sees it; the command frame is last.

    ``secured_bytes``: the command is a CAN FD frame of that many bytes (SecOC). ``extra``: more periodic
    messages (an attacker's).
    """
    ts = _period(contract.sensors, sensor_period_s)
    command_period = ts if event_triggered else _period(contract.command, controller_period_s)
    chassis = [] if contract.chassis is None else [_control_spec(contract.chassis,
                                                                 _period(contract.chassis, sensor_period_s))]
    return [*_restbus_specs(db, contract, preset), *extra, _control_spec(contract.sensors, ts), *chassis,
            _control_spec(contract.command, command_period, fd_bytes=secured_bytes)]


def loop_delay_budget(db: Database, contract: Contract, preset: BusPreset, *, sensor_period_s: float | None,
                      controller_period_s: float | None, event_triggered: bool, secured_bytes: int | None = None,
                      extra: tuple[MessageSpec, ...] = ()) -> DelayBudget:
    """The worst-case loop delay of ``preset`` with these task periods (None: the DBC's GenMsgCycleTime).

    ``db`` is the cantools database the contract came from; a sensor period given applies to both vehicle
    messages (as in the vehicle ECU; else each has its own cycle time). ``secured_bytes``: the command is a CAN
    FD frame of that many bytes (SecOC), with the preset's data bit rate. ``extra``: more periodic messages on the
    bus (an attacker's).
    """
    ts = _period(contract.sensors, sensor_period_s)
    tc = _period(contract.command, controller_period_s)
    command_period = ts if event_triggered else tc
    specs = loop_message_specs(db, contract, preset, sensor_period_s=sensor_period_s,
                               controller_period_s=controller_period_s, event_triggered=event_triggered,
                               secured_bytes=secured_bytes, extra=extra)
    report = response_times(specs, preset.bitrate, preset.data_bitrate)
    sensor = _wcrt(report, contract.sensors.name)
    command = _wcrt(report, contract.command.name)
    if event_triggered and sensor is not None:
        # The command is queued on the sensor frame's arrival: R_s of jitter on its queuing instant.
        specs[-1] = specs[-1]._replace(jitter_s=sensor)
        report = response_times(specs, preset.bitrate, preset.data_bitrate)
        command = _wcrt(report, contract.command.name)
    bit = Fraction(1, preset.bitrate)
    granularity = 2 * bit
    task = Fraction(0) if event_triggered else ts
    if sensor is None or command is None:
        total = hold = math.inf
    elif event_triggered:
        total = float(command + granularity)
        hold = float(command_period + command)
    else:
        total = float(sensor + task + command + granularity)
        hold = float(command_period + command)
    return DelayBudget(
        preset=preset.name, bitrate=preset.bitrate, sensor_period_s=float(ts), controller_period_s=float(tc),
        event_triggered=event_triggered,
        sensor_wcrt_s=math.inf if sensor is None else float(sensor), task_wait_s=float(task),
        command_wcrt_s=math.inf if command is None else float(command), granularity_s=float(granularity),
        total_s=total, hold_s=hold, utilization=float(report.utilization), messages=len(specs),
        schedulable=report.schedulable, assumes_no_errors=preset.bit_error_rate == 0)


def response_times(specs: list[MessageSpec], bitrate: int, data_bitrate: int | None) -> RtaReport:
    """:func:`canhil.bus.rta.analyze`, from the on-disk cache when the same messages were analysed before by the
    same code: in exact fractions it took a tenth of a short run's start-up, and every run reports it."""
    key = (repr(specs), bitrate, data_bitrate, source_digest("bus"))
    return cached("response-times", key, lambda: analyze(specs, bitrate, data_bitrate))


def _wcrt(report: RtaReport, name: str) -> Fraction | None:
    return next(r.wcrt_s for r in report.results if r.name == name)
