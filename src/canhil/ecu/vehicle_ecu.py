"""The vehicle-dynamics ECU: the HIL side. It owns the plant, the sensors, the rest of the bus and the bus timing.

:class:`VehicleSide` is the plant, its sensors and what a command does; :class:`VehicleEcu` puts it on the
emulated bus described here (and :mod:`canhil.ecu.wire` on a real one, with the wire's own timing).

The plant is whichever ``--plant`` names (:mod:`canhil.vehicle.plants`); the ECU reads and steers it through the
one plant interface, and ends the run at the next sensor sample if the plant leaves its valid range.

Every frame this ECU transmits (its own and the restbus) is queued in the bus engine at its request time and
handed to the transport at its emulated end of frame. Every frame it receives from the controller is
queued in the engine at the moment it arrives and takes effect in the plant at its emulated end of frame. So the
controller, which only sees its transport, experiences the delays of the configured bus.

The loop delay of a command is the instant it takes effect minus the sampling instant of the sensor frame it was
computed from: the one it echoes (``EchoSampleTime``), or, on a network whose command has no echo, the newest
sensor frame delivered to the controller before the command was sent (this ECU knows both on the emulated bus:
the frames it hands over and when a command arrives; on a real bus, the frames it sent and when a command was
received). A network without a status has every valid command applied; without a steering angle in the command,
this ECU closes the force loop of eq. (49) itself, as a force-controlled steering actuator does.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any, NamedTuple

from canhil.bus.canfd import FdFrame
from canhil.bus.engine import FrameRecord
from canhil.bus.frame import Frame
from canhil.bus.presets import BusPreset
from canhil.bus.session import BusSession
from canhil.bus.stats import ResponseStats, delay_summary
from canhil.clock import NS_PER_S, Clock, Event, VirtualClock
from canhil.codec.e2e import E2EState, E2EStatus
from canhil.codec.messages import Contract, CtrlStatus, MessageCodec, sample_time_ms
from canhil.control.inner import default_inner, make_inner_loop
from canhil.ecu.faults import KINDS as FAULT_KINDS
from canhil.ecu.faults import Fault, FaultPlan
from canhil.ecu.metrics import INVALID_STATE, RunMetrics, bus_figures
from canhil.errors import InputError
from canhil.secure.attacks import Attacker, AttackSpec
from canhil.secure.keys import Key
from canhil.secure.secoc import SecOCReceiver
from canhil.trace.loop_delay import LoopDelay, NewestSample
from canhil.vehicle.manoeuvres import Manoeuvre, yaw_rate_reference
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import ST, PlantSpec, make_plant

VDM, LCC = "VDM", "LCC"
EMULATED_TIMING = "emulated"  # the summary's ``bus_timing`` of a real-time run on the emulated bus
ECHO_MEASURE = "echo"  # the summary's loop_delay_measure: from the sample the command echoes
DELIVERED_MEASURE = "newest-delivered-sample"  # ... from the newest sample delivered before the command was sent


# The tags of the frames of a network without echo (by the functional form: a class body's string annotations
# would each be compiled at every start): a sensor frame's message and sampling instant (ns), a command's message
# and when it arrived, i.e. was sent (ns).
class SensorFrame(NamedTuple):
    name: str
    sampled_ns: int
class CommandRequest(NamedTuple):
    name: str
    sent_ns: int


class VehicleConfig:
    """What the HIL side runs: the scenario, the vehicle, the bus and the task timing. One per run,
    never compared or copied."""

    __slots__ = ("scenario", "params", "preset", "sensor_period_ns", "chassis_period_ns", "command_timeout_ns",
                 "tick_ns", "faults", "record", "secoc_key", "u_max", "payload_counts", "plant")

    def __init__(self, scenario: Manoeuvre, params: VehicleParams, preset: BusPreset | None, *,
                 sensor_period_ns: int = 10_000_000, chassis_period_ns: int = 10_000_000,
                 command_timeout_ns: int = 50_000_000, tick_ns: int = 1_000_000, faults: FaultPlan | None = None,
                 record: bool = False, secoc_key: Key | None = None, u_max: float | None = None,
                 payload_counts: bool = False, plant: PlantSpec = ST) -> None:
        self.scenario, self.params, self.preset = scenario, params, preset  # no preset: a real bus's own timing
        self.plant = plant  # which plant runs (canhil.vehicle.plants)
        self.sensor_period_ns = sensor_period_ns
        self.chassis_period_ns = chassis_period_ns
        self.command_timeout_ns = command_timeout_ns  # no valid command for this long → driver steering
        self.tick_ns = tick_ns  # plant bookkeeping, driver steering and metrics grid
        self.faults = faults if faults is not None else FaultPlan()
        self.record = record  # keep the 1 ms time series (for figures); off for long runs
        self.secoc_key = secoc_key  # set: commands must carry a valid SecOC authenticator of this key (first)
        self.u_max = u_max  # the Fyf limit of the controller it runs with (its file's u_max), if known
        self.payload_counts = payload_counts  # summarise every command payload used (who sent it: told later)


class VehicleSide:
    """Everything of the vehicle ECU but the bus: the plant, its sensors, the commands' effect and the metrics.

    :class:`VehicleEcu` puts it on the emulated bus, :class:`canhil.ecu.wire.WireVehicleEcu` on a real one; a
    subclass says how its own frames leave (:meth:`_queue_own`), feeds :meth:`_use_command` the commands it
    received and adds its bus figures to :meth:`finish`. ``send`` puts a frame on the transport."""

    def __init__(self, clock: Clock, contract: Contract, config: VehicleConfig,
                 send: Callable[[Frame], None]) -> None:
        self.clock = clock
        self.contract = contract
        self.cfg = config
        self._send = send
        p = config.scenario.params_for(config.params)
        self.params = p
        self.plant = make_plant(config.plant, p, config.scenario)
        self.plant_event = None  # the plant left its valid range (then the run ended there)
        self._loop: LoopDelay[int] = LoopDelay(contract.sample_time_wrap_ms * 1_000_000)  # instants in ns
        self._last_cmd_ns: int | None = None
        self.controlled = False  # True while valid controller commands steer the car
        cmd = contract.command
        demand = cmd.by_name.get("FyfDemand")
        self.metrics = RunMetrics(config.u_max if demand is not None else None,
                                  demand.scale if demand is not None else 0.0, demand=demand is not None,
                                  status=contract.status)
        self._echo = contract.echo
        self._newest: NewestSample[int] = NewestSample()  # without echo: the samples handed to the transport
        # without a steering angle in the command, the actuator closes the force loop itself (eq. (49))
        self._force_loop = None if "SteerAngleCmd" in cmd.by_name else make_inner_loop(
            default_inner(p.cf), cf_front=p.cf, lf=p.lf, delta_max=p.steer_max)
        self.loop_delay = ResponseStats()  # nanosecond ticks
        self._real_time = not isinstance(clock, VirtualClock)  # in virtual time the lateness is zero by design
        self._cmd_rx = cmd.receiver(timeout_ns=config.command_timeout_ns)
        self._secoc_rx = (SecOCReceiver(cmd.frame_id, config.secoc_key, pdu_length=cmd.length)
                          if config.secoc_key is not None else None)
        self._own = [c for c in (contract.sensors, contract.chassis) if c is not None]
        self._tx = {c.name: c.sender() for c in self._own}  # alive counters
        config.faults.check_messages([c.name for c in self._own])
        self._extra = self.plant.extra_series  # outputs only this plant has (recorded beside SERIES)
        self.series: dict[str, list[float]] | None = {k: [] for k in SERIES + self._extra} if config.record \
            else None
        self._fyf_demand = 0.0
        self.used_from: Counter[str] = Counter()  # commands used, by the node that really sent them
        self.used_payloads: Counter[bytes] = Counter()  # on a transport every sender looks like LCC
        self.control_changes: list[tuple[int, bool]] = []  # (ns, controlled) at every change
        # the ECU imposes a varying speed on a plant that takes it (else the plant keeps or holds it itself)
        self._speed_varies = config.scenario.accel != 0.0 and self.plant.imposed_speed
        self._next_tick_ns = 0  # when the next 1 ms tick is due (see _run_ticks)
        # what the compiled ticks need, when they can run: no time series to record, and no speed imposed tick
        # by tick (so the reference is computed from what the plant's tick_reference gives now)
        self._compiled_ticks = None if self.series is not None or self._speed_varies else (
            config.scenario.segment_rows, self.plant.tick_reference(p), self.metrics.tracking)
        self.actions: list[dict[str, Any]] = []  # changes made while it runs (a live panel's), with their time

    def start(self) -> None:
        """The plant's tasks: its ticks (in real time), the sensor and chassis samples."""
        c = self.cfg
        if self._real_time:  # the plant keeps up with the wall clock instead of catching up in bursts
            self.clock.every(c.tick_ns, self._ticks_due, priority=2)
        self.clock.every(c.sensor_period_ns, self._sample_sensors, priority=3)
        if self.contract.chassis is not None:
            self.clock.every(c.chassis_period_ns, self._sample_chassis, priority=4)

    @property
    def receives(self) -> list[tuple[int, bool]]:
        """The (frame id, extended) pairs this ECU listens to on its transport."""
        c = self.contract.command
        return [(c.frame_id, c.extended)]

    def _advance_plant(self, now: int) -> None:
        """The ticks due by ``now`` (see :meth:`_run_ticks`), then the plant to ``now``: a handler reads its time
        once, since on the wall clock it moves between two reads and the next tick must not be before it."""
        self._run_ticks(now)
        self.plant.advance_to(now / NS_PER_S)

    def _run_ticks(self, through_ns: int) -> None:
        """Run the 1 ms ticks due by ``through_ns`` (inclusive), each at its own time.

        Nothing but this ECU's own handlers sees the plant, so each handler that reads or steers it first runs
        the ticks due before it, in the order the clock would have run them (a tick at the same instant as a
        sensor sample runs before it, one at the instant of a command after it). So in virtual time a tick is
        no clock event (ticks were half of a run's events); in real time a clock event runs the due ticks every
        tick period, so that a sensor sample does not wait for a burst of them."""
        t, tick = self._next_tick_ns, self.cfg.tick_ns
        if self.controlled and self._compiled_ticks is not None:  # all of it in one compiled call
            last = min(through_ns, self._last_cmd_ns + self.cfg.command_timeout_ns)  # then the watchdog's tick
            t = self.plant.run_ticks(t, last, tick, *self._compiled_ticks)
        while t <= through_ns:
            self._tick(t)
            t += tick
        self._next_tick_ns = t

    def _driver_steer(self, t_s: float) -> float:
        return self.cfg.scenario.steer(t_s)

    def _use_command(self, data: bytes, node: str, received_ns: int | None = None,
                     sent_ns: int | None = None) -> None:
        """A command frame takes effect now: check it and, if valid, it steers the car from now on.

        ``received_ns``: when it was received, if that was before now (a real bus's receive timestamp); the
        loop delay ends there. ``sent_ns``: when it was sent (default: received), on a network without echo the
        instant before which the newest delivered sample is the one it was computed from. Every frame the checks
        reject is counted by kind (:meth:`RunMetrics.e2e_error`), and so is an accepted one that shows frames lost
        before it (``OK_SOME_LOST``) or an intact one that is not used because earlier errors left the receiver
        INVALID (``INVALID_STATE``)."""
        now = self.clock.now()
        self._run_ticks(now - 1)  # a tick at this instant comes after the command (as its clock event did)
        self.plant.advance_to(now / NS_PER_S)
        codec = self.contract.command
        if self._secoc_rx is not None:
            data = self._secoc_rx.verify(data)
            if data is None:
                return  # counted by kind in the SecOC receiver
        rx = self._cmd_rx
        status = rx.check(data, now)
        if not rx.valid:
            if not status.usable:
                self.metrics.e2e_error(codec.name, status.name)
            elif rx.state is E2EState.INVALID:
                self.metrics.e2e_error(codec.name, INVALID_STATE)
            return
        if status is E2EStatus.OK_SOME_LOST:
            self.metrics.e2e_error(codec.name, status.name)
        values = codec.decode(data, check=False)
        ctrl = CtrlStatus.of(values["CtrlStatus"])
        if ctrl is None or not ctrl.applied:
            self._set_controlled(False, now)
            return
        last, self._last_cmd_ns = self._last_cmd_ns, now
        demand = values["FyfDemand"]
        self._fyf_demand = demand if demand is not None else math.nan
        self.metrics.command(demand, saturated=ctrl is CtrlStatus.SATURATED)
        self.used_from[node] += 1
        self.used_payloads[data] += 1
        if node == LCC:  # the real loop, not an attacker's
            end = now if received_ns is None else received_ns
            if self._echo:
                delay = self._loop.command(int(values["EchoSampleTime"]), end)
            else:  # from the newest sample delivered before the command was sent
                delay = self._newest.command(end if sent_ns is None else sent_ns, end)
            if delay is not None:
                self.loop_delay.add(delay)
        steer = values["SteerAngleCmd"]
        if steer is None:  # a force command: the actuator's own force loop, on the forces it measures
            out = self.plant.outputs()
            dt = (now - last) / NS_PER_S if last is not None else self.cfg.sensor_period_ns / NS_PER_S
            steer = self._force_loop.update(demand, out.fyf, out.r, out.vy, max(out.vx, 1.0),
                                            min(dt, self.cfg.command_timeout_ns / NS_PER_S))
        self.plant.set_steer_command(steer)
        self._set_controlled(True, now)

    def _set_controlled(self, on: bool, now: int) -> None:
        if on == self.controlled:
            return
        self.controlled = on
        self.control_changes.append((now, on))
        if not on:
            self.metrics.fallback_event()
            if self._force_loop is not None:
                self._force_loop.reset()
            self.plant.set_steer_command(self._driver_steer(now / NS_PER_S))

    def _ticks_due(self) -> None:
        self._run_ticks(self.clock.now())

    def _tick(self, now: int) -> None:
        """1 ms bookkeeping: plant step and metrics, command watchdog, driver steering while not controlled, time
        series. (The steps of :meth:`_driver_steer` written out: this runs every millisecond.) The outputs the
        metrics take do not depend on the steering command, so the plant is stepped and sampled in one call
        before the watchdog and the driver may change that command; the speed changes last."""
        t = now / NS_PER_S
        plant, scenario = self.plant, self.cfg.scenario
        delta_sw = scenario.steer(t)
        r_ref = yaw_rate_reference(delta_sw, plant.vx, self.params)
        plant.advance_and_sample(t, r_ref, self.metrics.tracking)
        if self.controlled and (self._last_cmd_ns is None or now - self._last_cmd_ns > self.cfg.command_timeout_ns):
            self._set_controlled(False, now)
        if not self.controlled:
            plant.set_steer_command(delta_sw)
        if self.series is not None:
            out = plant.outputs()
            row = (t, delta_sw, plant.delta_cmd, out.delta, out.fyf, self._fyf_demand, out.vx, out.vy, out.r, r_ref,
                   out.ay, 1.0 if self.controlled else 0.0)
            if self._extra:
                row += plant.extra_values()
            for key, value in zip(self.series, row):
                self.series[key].append(value)
        if self._speed_varies:
            vx = scenario.speed(t)
            if vx != plant.vx:
                plant.set_vx(vx)

    def _sample_sensors(self) -> None:
        now = self.clock.now()
        self._advance_plant(now)
        if self.plant.event is not None:  # it integrates no further: the run ends at this sample
            self._plant_left_range()
            return
        t = now / NS_PER_S
        out = self.plant.outputs()
        sample_ms = sample_time_ms(now, self.contract.sample_time_wrap_ms)
        self._loop.sensor(sample_ms, now)
        values = {
            "YawRate": out.r,
            "LatAccel": out.ay,
            "VehSpeed": out.vx,
            "SteerWheelReq": self._driver_steer(t),
            "SampleTime": sample_ms,
        }
        self._emit(self.contract.sensors, values, now)

    def _sample_chassis(self) -> None:
        now = self.clock.now()
        self._advance_plant(now)
        out = self.plant.outputs()
        values = {"FyfActual": out.fyf, "LatVelocity": out.vy, "SteerAngleActual": out.delta}
        self._emit(self.contract.chassis, values, now)

    def _emit(self, codec: MessageCodec, values: dict[str, float], now: int) -> None:
        tag = codec if self._echo or codec is not self.contract.sensors else SensorFrame(codec.name, now)
        for data in self.cfg.faults.outgoing(codec, self._tx[codec.name], values, now):
            self._queue_own(codec, data, tag)

    def _plant_left_range(self) -> None:
        if self.plant_event is None:
            self.plant_event = self.plant.event
            self.clock.stop()

    # -- changes while it runs (a live panel's controls) ---------------------------------------------------
    def note(self, action: str, what: str, at_ns: int | None = None) -> None:
        """Record a change made while the run goes on (it appears in the summary's ``actions``) at ``at_ns``
        (default now: on the wall clock, read once by the change itself, since now moves between two reads)."""
        t = self.clock.now() if at_ns is None else at_ns
        self.actions.append({"t_s": t / NS_PER_S, "action": action, "what": what})

    def start_fault(self, message: str, kind: str) -> None:
        """From now until :meth:`stop_fault`, commit ``kind`` on this ECU's own ``message`` frames."""
        if kind not in FAULT_KINDS:
            raise InputError(f"fault kind {kind!r} unknown (known: {', '.join(FAULT_KINDS)})")
        now = self.clock.now()
        plan = FaultPlan((Fault(message, kind, now, 2**62),))
        plan.check_messages([c.name for c in self._own])
        self.cfg.faults.faults += plan.faults
        self.note("start fault", f"{message}:{kind}", now)

    def stop_fault(self, message: str, kind: str) -> None:
        now, faults = self.clock.now(), self.cfg.faults
        faults.faults = tuple(f._replace(end_ns=now) if (f.message, f.kind) == (message, kind) and f.end_ns > now
                              else f for f in faults.faults)
        self.note("stop fault", f"{message}:{kind}", now)

    @property
    def fyf_demand(self) -> float:
        """The front force the last applied command asked for (N)."""
        return self._fyf_demand

    @property
    def secoc_rejected(self) -> int:
        """Commands SecOC refused so far (0 without SecOC)."""
        return 0 if self._secoc_rx is None else sum(self._secoc_rx.failures.values())

    def _queue_own(self, codec: MessageCodec, data: bytes, tag: object) -> None:
        """One of this ECU's own frames, to go out on the bus (``tag``: its codec, or a :class:`SensorFrame`
        on a network without echo, whose delivery :meth:`_use_command` then needs to know)."""
        raise NotImplementedError

    def _add_plant_and_commands(self, summary: dict[str, Any]) -> None:
        """The summary's account of the plant (which one; where it left its valid range) and of the commands
        used: by sender, by payload (when asked), SecOC's verdicts."""
        summary["loop_delay_measure"] = ECHO_MEASURE if self._echo else DELIVERED_MEASURE
        summary["plant"] = self.cfg.plant.text
        if self.plant.variables:
            summary["plant_variables"] = self.plant.variables
        if self.plant.event is not None:
            self.plant_event = self.plant.event
            summary["plant_event"] = self.plant_event.to_dict()
        summary["commands_used_by_sender"] = dict(self.used_from)
        if self.cfg.payload_counts:
            summary["used_payloads"] = {data.hex(): n for data, n in self.used_payloads.items()}
        rx = self._secoc_rx
        if rx is not None:
            summary["secoc"] = {"accepted": rx.accepted, "rejected": dict(rx.failures)}


class VehicleEcu(VehicleSide):
    """Plant + sensors + the emulated bus (a :class:`BusSession` with nodes VDM and LCC and the restbus).
    ``send`` puts a frame on the transport."""

    def __init__(self, clock: Clock, contract: Contract, config: VehicleConfig, send: Callable[[Frame], None],
                 bus: BusSession) -> None:
        super().__init__(clock, contract, config, send)
        self.bus = bus
        self.timing = bus.timing
        # the bus's own conversions, bound once (they run for every frame and every wake-up)
        self._bits_ceil, self._bits_floor, self._ns_ceil = bus.timing.bits_ceil, bus.timing.bits_floor, \
            bus.timing.ns_ceil
        self._next_event_time = bus.engine.next_event_time  # what BusSession.next_event_time asks, without its call
        self._wake_at: int | None = None
        self.emit_lateness = ResponseStats()  # handed to the transport this late after the emulated end of frame
        self.observers: list[Callable[[FrameRecord], None]] = []  # told of every frame the bus delivered
        self.attackers: list[Attacker] = []  # attacker nodes (canhil.secure.attacks), started with this ECU
        # restbus messages not handed to the transport: an in-process channel on which no ECU receives them
        # (set by the virtual-time runner; on a real bus every frame goes out)
        self.not_handed_over: frozenset[str] = frozenset()
        self._pending = 0  # frames this ECU queued (its own, commands, injected) not yet delivered
        self._bus_may_lag = False  # set by start(): see _lagging_bus_allowed
        self._restbus_event: Event | None = None  # the next restbus release, while the bus does not lag

    # -- wiring -------------------------------------------------------------------------------------------
    def start(self) -> None:
        super().start()
        self._bus_may_lag = self._lagging_bus_allowed()
        if not self._bus_may_lag:
            self._schedule_restbus()
        for attacker in self.attackers:
            attacker.start()

    def on_frame(self, frame: Frame) -> None:
        """A frame from the transport: only the controller's command frames enter the emulated bus."""
        codec = self.contract.by_id(frame.can_id, frame.extended)
        if codec is not self.contract.command:
            return
        self._queue(LCC, frame, codec if self._echo else CommandRequest(codec.name, self.clock.now()))

    def add_node(self, name: str) -> None:
        """Another node on the emulated bus (an attacker): it sends with :meth:`inject`."""
        self.bus.add_node(name)

    def inject(self, node: str, frame: Frame | FdFrame, tag: object, *, length: str = "exact") -> None:
        """Queue a frame of another node now; if it carries the command ID the vehicle treats it as a command.

        ``length="worst"`` charges it the worst-case stuffed length (see :meth:`BusEngine.queue`)."""
        self._queue(node, frame, tag, length)

    # -- the bus emulation --------------------------------------------------------------------------------
    def _lagging_bus_allowed(self) -> bool:
        """May the bus lag behind the clock while none of this ECU's frames is pending?

        In virtual time, when no restbus frame goes to the transport and nobody observes the wire's frames as
        they end (an attacker does), a restbus frame's end changes nothing until this ECU next queues a frame or
        one of its frames ends. The bus is then only run when this ECU queues (:meth:`_queue` pumps it first)
        and at the end of its own frames, not at every restbus release and end of frame: the engine's results
        are the same whether it is advanced in one step or many, and the trace and the monitor take every
        frame's time from its record. This halves the events of a run on a loaded bus."""
        restbus = self.bus.restbus
        quiet = restbus is None or all(m.name in self.not_handed_over for m in restbus.messages)
        return not self._real_time and quiet and not self.observers and not self.attackers

    def _queue_own(self, codec: MessageCodec, data: bytes, tag: object) -> None:
        self._queue(VDM, Frame(codec.frame_id, data, extended=codec.extended), tag)

    def _queue(self, node: str, frame: Frame | FdFrame, tag: object, length: str = "exact") -> None:
        """Queue a frame now. ``now`` is read once: on the wall clock it moves between two reads."""
        now = self.clock.now()
        self._pump(now)
        self.bus.queue(node, frame, self._bits_ceil(now), tag, length=length)
        self._pending += 1
        self._reschedule()

    def _schedule_restbus(self) -> None:
        t = self.bus.next_release()
        if t is not None:
            self._restbus_event = self.clock.call_at(self._ns_ceil(t), self._release_restbus, priority=1)

    def _release_restbus(self) -> None:
        self._pump()
        self._schedule_restbus()
        self._reschedule()

    def _pump(self, now: int | None = None) -> None:
        """Run the bus up to now and act on the frames delivered by then."""
        for rec in self.bus.advance(self._bits_floor(self.clock.now() if now is None else now)):
            self._delivered(rec)

    def _reschedule(self) -> None:
        if self._bus_may_lag and not self._pending:
            return  # the bus catches up when this ECU next queues (see _lagging_bus_allowed)
        t = self._next_event_time()
        if t is None:
            return
        t_ns = self._ns_ceil(math.ceil(t))  # the next whole bit: a CAN FD data phase ends between them
        if self._wake_at is None or t_ns < self._wake_at or self._wake_at < self.clock.now():
            self._wake_at = t_ns
            self.clock.call_at(t_ns, self._wake, priority=0)

    def _wake(self) -> None:
        """A frame ends now: :meth:`_pump` written out (this runs at every end of frame)."""
        if self._wake_at is not None and self._wake_at <= self.clock.now():
            self._wake_at = None
        for rec in self.bus.advance(self._bits_floor(self.clock.now())):
            self._delivered(rec)
        self._reschedule()

    def _delivered(self, rec: FrameRecord) -> None:
        """A frame reached its end of frame (the bus has counted and traced it): a command takes effect, any
        other goes to the transport."""
        for observe in self.observers:
            observe(rec)
        if type(rec.tag) is str and rec.tag in self.not_handed_over:  # a restbus release (its message's name)
            return
        self._pending -= 1  # only read while the bus may lag: then every frame here came from _queue (a lost
        # one never does: the count stays above zero, and the bus no longer lags)
        command = self.contract.command
        if rec.frame.can_id == command.frame_id and rec.frame.extended == command.extended:
            sent = rec.tag.sent_ns if type(rec.tag) is CommandRequest else None
            self._use_command(rec.frame.data, rec.node, sent_ns=sent)  # whoever sent it: a receiver cannot tell
        else:
            self._send(rec.frame)
            if self._real_time:
                self.emit_lateness.add(max(0, self.clock.now() - self._ns_ceil(rec.end)))
            if type(rec.tag) is SensorFrame:  # a network without echo: the controller has this sample now
                self._newest.sensor(rec.tag.sampled_ns, self.clock.now())

    # -- changes while it runs that only the emulated bus has -----------------------------------------------
    def start_attack(self, spec: AttackSpec) -> None:
        """An attacker node joins the bus now and attacks from now until its END or :meth:`stop_attack`.

        Its observer must see every frame at its end, so the bus stops lagging (see _lagging_bus_allowed)."""
        attacker = Attacker(spec, self)
        if self._bus_may_lag:
            self._pump()
            self._bus_may_lag = False
            self._schedule_restbus()
            self._reschedule()
        self.attackers.append(attacker)
        attacker.start()
        self.note("start attack", spec.label(), attacker.start_ns)

    def stop_attack(self, kind: str) -> None:
        """End every running attack of ``kind``."""
        for attacker in self.attackers:
            if attacker.spec.kind == kind and attacker.active():
                attacker.stop()
                self.note("stop attack", attacker.spec.label(), attacker.end_ns)

    def scale_restbus(self, factor: float) -> None:
        """From now on the restbus plays at ``factor`` times the rates of its preset."""
        now = self.clock.now()
        self._pump(now)
        self.bus.scale_restbus(factor, self._bits_floor(now) + 1)  # after what _pump released
        if self._restbus_event is not None:
            self._restbus_event.cancel()
            self._restbus_event = None
        if not self._bus_may_lag:
            self._schedule_restbus()
        self.note("scale restbus", f"{factor:g}", now)

    # -- end of run ---------------------------------------------------------------------------------------
    def finish(self) -> dict[str, Any]:
        """Bring the bus and plant up to now, free what the plant holds, return the summary."""
        self._pump()
        self._advance_plant(self.clock.now())
        self.plant.close()
        return self.summary()

    def summary(self, *, windows: bool = True) -> dict[str, Any]:
        """The summary of the run so far (:meth:`finish` brings it up to now first); ``windows=False`` leaves
        out what costs time in proportion to the run's length: the list of every load window and the peak load
        (None) over them."""
        summary = self.metrics.summary(bus_figures(self.bus.summary(self._bits_floor(self.clock.now()),
                                                                    windows=windows)))
        summary["loop_delay_s"] = delay_summary(self.loop_delay)
        summary["emit_lateness_s"] = delay_summary(self.emit_lateness)
        summary["bus"] = self.cfg.preset.to_dict()
        if self._real_time:  # beside a run on the wire's own timing (canhil.ecu.wire); virtual time is emulated
            summary["bus_timing"] = EMULATED_TIMING
        self._add_plant_and_commands(summary)
        if self.bus.engine.bus_offs:
            summary["bus_off_events"] = dict(self.bus.engine.bus_offs)
        if self.attackers:
            summary["attacks"] = [a.summary() for a in self.attackers]
        if self.actions:
            summary["actions"] = list(self.actions)
        return summary

SERIES = ("t", "steer_request", "steer_cmd", "steer_actual", "fyf", "fyf_demand", "vx", "vy", "r", "r_ref",
          "ay", "controlled")

