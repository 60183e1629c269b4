"""The lateral-controller ECU: decode sensor frames, run the law, clamp Fyf to ±u_max, steer, send LCC_Command.

It only speaks python-can: the delays it suffers are whatever the bus emulation in the vehicle ECU makes them.
Data are used only while their E2E receiver says VALID and they are younger than the timeout; otherwise the ECU
is in FALLBACK (or INIT before the first valid data) and says so in ``CtrlStatus``. The timeout is set from the
period the sensor frames come at (:mod:`canhil.ecu.timeouts`): a fixed one shorter than that period would never
see fresh data, and the loop would never close. The law is a :class:`canhil.ecu.laws.Law`: a packaged one or
the user's controller, and everything here is the same for both. A period in which the law has no usable
command (:class:`LawFault`) is sent as FAULT. On a network whose command has no status the ECU cannot say INIT,
FALLBACK or FAULT: it then sends nothing until it has a command again (the vehicle times out).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any

from canhil.bus.canfd import FdFrame, fd_length
from canhil.bus.frame import Frame
from canhil.clock import NS_PER_S, Clock
from canhil.codec.e2e import E2EReceiver, E2EState, PlainReceiver
from canhil.codec.messages import Contract, CtrlStatus, MessageCodec
from canhil.control.inner import make_inner_loop
from canhil.ecu.faults import FaultPlan
from canhil.ecu.laws import Law, LawFault
from canhil.ecu.timeouts import MIN_DATA_TIMEOUT_NS
from canhil.secure.keys import Key
from canhil.secure.secoc import SecOCSender
from canhil.vehicle.tyre import make_tyre


class ControllerConfig:
    """How the controller ECU runs: its task timing, its data timeout, its own faults and its SecOC key.
    One per run, never compared or copied."""

    __slots__ = ("period_ns", "offset_ns", "event_triggered", "data_timeout_ns", "faults", "secoc_key",
                 "payload_counts")

    def __init__(self, *, period_ns: int = 10_000_000, offset_ns: int = 0, event_triggered: bool = False,
                 data_timeout_ns: int = MIN_DATA_TIMEOUT_NS, faults: FaultPlan | None = None,
                 secoc_key: Key | None = None, payload_counts: bool = False) -> None:
        self.period_ns = period_ns
        self.offset_ns = offset_ns  # phase of the periodic task from the ECU's start
        self.event_triggered = event_triggered  # compute on every valid sensor frame instead of periodically
        self.data_timeout_ns = data_timeout_ns  # sensor data older than this are not used
        self.faults = faults if faults is not None else FaultPlan()
        self.secoc_key = secoc_key  # set: commands are SecOC-secured CAN FD frames, authenticated with this key
        self.payload_counts = payload_counts  # summarise every command payload sent (to tell forged ones apart)


class _Input:
    """Latest valid values of one received message, with their E2E receiver."""

    def __init__(self, codec: MessageCodec, timeout_ns: int) -> None:
        self.codec = codec
        self.rx: E2EReceiver | PlainReceiver = codec.receiver(timeout_ns=timeout_ns)
        self.values: dict[str, float] | None = None
        self.at_ns = 0
        self.timed_out = False

    def fresh(self, now: int) -> bool:
        return (self.values is not None and self.rx.state is E2EState.VALID
                and now - self.at_ns <= self.rx.timeout_ns)


class _NoInput:
    """The chassis input of a network that has no chassis message: never fresh."""

    values = None

    def fresh(self, now: int) -> bool:
        return False


class ControllerEcu:
    """Periodic (or event-triggered) lateral controller; ``send`` puts a frame on the transport."""

    def __init__(self, clock: Clock, contract: Contract, law: Law, config: ControllerConfig,
                 send: Callable[[Frame], None]) -> None:
        self.clock = clock
        self.contract = contract
        self.law = law
        self.cfg = config
        self._send = send
        p = law.vehicle
        self.params = p
        front = make_tyre(p.tyre_model, p.cf, p.mu, p.fzf)
        self.inner = make_inner_loop(law.inner, cf_front=p.cf, lf=p.lf, delta_max=p.steer_max,
                                     slip_for_force=front.slip)
        self._needs_chassis = law.needs_chassis
        self.sensors = _Input(contract.sensors, config.data_timeout_ns)
        self.chassis = _Input(contract.chassis, config.data_timeout_ns) if contract.chassis is not None \
            else _NoInput()
        self._inputs = {i.codec.name: i for i in (self.sensors, self.chassis) if isinstance(i, _Input)}
        self._silent_unless_applied = not contract.status  # the command cannot say INIT or FALLBACK
        self.withheld = 0  # commands not sent for that reason
        config.faults.check_messages([contract.command.name])
        self._tx = contract.command.sender()  # the command stream's alive counter
        cmd = contract.command  # and its SecOC freshness counter, when secured
        self._secoc_tx = SecOCSender(cmd.frame_id, config.secoc_key) if config.secoc_key is not None else None
        self.status = CtrlStatus.INIT
        self._last_compute_ns: int | None = None
        self.e2e_errors: Counter[tuple[str, str]] = Counter()
        self.fallback_events = 0
        self.commands: Counter[str] = Counter()
        self.sent_payloads: Counter[bytes] = Counter()

    def start(self) -> None:
        self._reset_law()  # a controller object used before starts this run afresh
        if not self.cfg.event_triggered:
            self.clock.every(self.cfg.period_ns, self._task, offset=self.cfg.offset_ns, priority=5)
        else:
            self.clock.every(self.cfg.period_ns, self._watchdog, offset=self.cfg.offset_ns, priority=5)

    # -- receive ------------------------------------------------------------------------------------------
    @property
    def receives(self) -> list[tuple[int, bool]]:
        """The (frame id, extended) pairs this ECU listens to on its transport."""
        return [(i.codec.frame_id, i.codec.extended) for i in self._inputs.values()]

    def on_frame(self, frame: Frame) -> None:
        codec = self.contract.by_id(frame.can_id, frame.extended)
        inp = self._inputs.get(codec.name) if codec is not None else None
        if inp is None:
            return
        now = self.clock.now()
        status = inp.rx.check(frame.data, now)
        if not inp.rx.valid:
            if status.name not in ("OK", "OK_SOME_LOST", "INITIAL"):
                self.e2e_errors[(codec.name, status.name)] += 1
            return
        inp.values = codec.decode(frame.data, check=False)
        inp.at_ns = now
        inp.timed_out = False
        if self.cfg.event_triggered and inp is self.sensors:
            self._compute()

    # -- tasks --------------------------------------------------------------------------------------------
    def _check_timeouts(self) -> None:
        now = self.clock.now()
        for inp in self._inputs.values():
            if inp.rx.poll_timeout(now) and not inp.timed_out and inp.values is not None:
                inp.timed_out = True
                self.e2e_errors[(inp.codec.name, "NO_NEW_DATA")] += 1

    def _task(self) -> None:
        self._check_timeouts()
        self._compute()

    def _watchdog(self) -> None:
        """Event-triggered mode: still notice missing data and say FALLBACK."""
        self._check_timeouts()
        if not self.sensors.fresh(self.clock.now()):
            self._compute()

    def _compute(self) -> None:
        now = self.clock.now()
        s, c = self.sensors, self.chassis
        ok = s.fresh(now) and (c.fresh(now) or not self._needs_chassis)
        if not ok:
            self._enter(CtrlStatus.FALLBACK if self.status is not CtrlStatus.INIT else CtrlStatus.INIT)
            self._last_compute_ns = None
            echo = int(s.values["SampleTime"]) if s.values is not None else 0
            self._transmit(0.0, 0.0, echo)
            return
        dt = self.cfg.period_ns / NS_PER_S
        if self.cfg.event_triggered and self._last_compute_ns is not None:
            dt = max(1e-6, min((now - self._last_compute_ns) / NS_PER_S, 4 * dt))
        self._last_compute_ns = now
        sv = s.values
        cv = c.values if c.fresh(now) else None
        try:
            demand, steer = self.law.step(now, dt, sv, cv)
        except LawFault:  # the law said what went wrong; the vehicle must not apply this period's command
            self._enter(CtrlStatus.FAULT)
            self._last_compute_ns = None
            self._transmit(0.0, 0.0, int(sv["SampleTime"]))
            return
        u_max = self.law.u_max
        fyf = min(u_max, max(-u_max, demand))  # canhil's clamp, whoever computed the demand
        saturated = fyf != demand
        if steer is None:  # the inner force loop (eq. (49)) turns the demand into the steering angle
            vx = max(sv["VehSpeed"], 1.0)
            fyf_actual = cv["FyfActual"] if cv is not None else None
            vy_inner = cv["LatVelocity"] if cv is not None else None
            delta = self.inner.update(fyf, fyf_actual, sv["YawRate"], vy_inner, vx, dt)
        else:  # the law steers itself, within the actuator's range
            limit = self.params.steer_max
            delta = min(limit, max(-limit, steer))
            saturated = saturated or delta != steer
        self._enter(CtrlStatus.SATURATED if saturated else CtrlStatus.ACTIVE)
        self._transmit(fyf, delta, int(sv["SampleTime"]))

    def _enter(self, status: CtrlStatus) -> None:
        if status is not self.status and status in (CtrlStatus.FALLBACK, CtrlStatus.FAULT):
            if status is CtrlStatus.FALLBACK:
                self.fallback_events += 1
            self._reset_law()
            self.inner.reset()
        self.status = status

    def _reset_law(self) -> None:
        try:
            self.law.reset()
        except LawFault:
            pass  # recorded by the law; its next step says whether it recovered

    def _transmit(self, fyf: float, delta: float, echo: int) -> None:
        if self._silent_unless_applied and not self.status.applied:
            self.withheld += 1
            return
        codec = self.contract.command
        values = {"FyfDemand": fyf, "SteerAngleCmd": delta, "EchoSampleTime": echo,
                  "CtrlStatus": self.status.value}
        self.commands[self.status.name] += 1
        secoc = self._secoc_tx
        for data in self.cfg.faults.outgoing(codec, self._tx, values, self.clock.now()):
            self.sent_payloads[data] += 1
            if secoc is None:
                self._send(Frame(codec.frame_id, data, extended=codec.extended))
            else:  # the E2E-protected PDU is the authentic PDU of the secured one
                secured = secoc.protect(data)
                secured += bytes(fd_length(len(secured)) - len(secured))  # padding, if a fault shortened it
                self._send(FdFrame(codec.frame_id, secured, extended=codec.extended))

    def finish(self) -> dict[str, Any]:
        """The summary of the run (the controller keeps nothing that needs bringing up to date)."""
        errors: dict[str, dict[str, int]] = {}
        for (msg, kind), n in sorted(self.e2e_errors.items()):
            errors.setdefault(msg, {})[kind] = n
        summary = {"commands": dict(self.commands), "e2e_errors": errors, "fallback_events": self.fallback_events,
                   "status": self.status.name, "data_timeout_s": self.cfg.data_timeout_ns / NS_PER_S,
                   **self.law.summary()}
        if self._silent_unless_applied:
            summary["commands_withheld"] = self.withheld  # INIT, FALLBACK, FAULT: the network's command cannot say so
        if self.cfg.payload_counts:
            summary["sent_payloads"] = {data.hex(): n for data, n in self.sent_payloads.items()}
        return summary
