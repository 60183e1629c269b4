"""The vehicle-dynamics ECU: the HIL side. It owns the plant, the sensors, the rest of the bus and the bus timing.

The plant is whichever ``--plant`` names (:mod:`canhil.vehicle.plants`); the ECU reads and steers it through the
one plant interface, and ends the run at the next sensor sample if the plant leaves its valid range.

Every frame this ECU transmits (its own and the restbus) is queued in the bus engine at its request time and
handed to the transport at its emulated end of frame. Every frame it receives from the controller is
queued in the engine at the moment it arrives and takes effect in the plant at its emulated end of frame. So the
controller, which only sees its transport, experiences the delays of the configured bus.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from canhil.bus.canfd import FdFrame
from canhil.bus.engine import FrameRecord
from canhil.bus.frame import Frame
from canhil.bus.presets import BusPreset
from canhil.bus.session import BusSession
from canhil.bus.stats import ResponseStats, delay_summary
from canhil.clock import NS_PER_S, Clock, VirtualClock
from canhil.codec.messages import Contract, CtrlStatus, MessageCodec, sample_time_ms
from canhil.ecu.faults import FaultPlan
from canhil.ecu.metrics import RunMetrics
from canhil.secure.attacks import Attacker
from canhil.secure.keys import Key
from canhil.secure.secoc import SecOCReceiver
from canhil.trace.loop_delay import LoopDelay
from canhil.vehicle.manoeuvres import Manoeuvre, yaw_rate_reference
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import ST, PlantSpec, make_plant

VDM, LCC = "VDM", "LCC"


class VehicleConfig:
    """What the HIL side runs: the scenario, the vehicle, the bus and the task timing. One per run,
    never compared or copied."""

    __slots__ = ("scenario", "params", "preset", "sensor_period_ns", "chassis_period_ns", "command_timeout_ns",
                 "tick_ns", "faults", "record", "secoc_key", "u_max", "payload_counts", "plant")

    def __init__(self, scenario: Manoeuvre, params: VehicleParams, preset: BusPreset, *,
                 sensor_period_ns: int = 10_000_000, chassis_period_ns: int = 10_000_000,
                 command_timeout_ns: int = 50_000_000, tick_ns: int = 1_000_000, faults: FaultPlan | None = None,
                 record: bool = False, secoc_key: Key | None = None, u_max: float | None = None,
                 payload_counts: bool = False, plant: PlantSpec = ST) -> None:
        self.scenario, self.params, self.preset = scenario, params, preset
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


class VehicleEcu:
    """Plant + sensors + the emulated bus (a :class:`BusSession` with nodes VDM and LCC and the restbus).
    ``send`` puts a frame on the transport."""

    def __init__(self, clock: Clock, contract: Contract, config: VehicleConfig, send: Callable[[Frame], None],
                 bus: BusSession) -> None:
        self.clock = clock
        self.contract = contract
        self.cfg = config
        self._send = send
        self.bus = bus
        self.timing = bus.timing
        # the bus's own conversions, bound once (they run for every frame and every wake-up)
        self._bits_ceil, self._bits_floor, self._ns_ceil = bus.timing.bits_ceil, bus.timing.bits_floor, \
            bus.timing.ns_ceil
        self._next_event_time = bus.engine.next_event_time  # what BusSession.next_event_time asks, without its call
        p = config.scenario.params_for(config.params)
        self.params = p
        self.plant = make_plant(config.plant, p, config.scenario)
        self.plant_event = None  # the plant left its valid range (then the run ended there)
        self._wake_at: int | None = None
        self._loop: LoopDelay[int] = LoopDelay(contract.sample_time_wrap_ms * 1_000_000)  # instants in ns
        self._last_cmd_ns: int | None = None
        self.controlled = False  # True while valid controller commands steer the car
        resolution = contract.command.by_name["FyfDemand"].scale
        self.metrics = RunMetrics(config.u_max, resolution)
        self.loop_delay = ResponseStats()  # nanosecond ticks
        self.emit_lateness = ResponseStats()  # handed to the transport this late after the emulated end of frame
        self._real_time = not isinstance(clock, VirtualClock)  # in virtual time the lateness is zero by design
        cmd = contract.command
        self._cmd_rx = cmd.receiver(timeout_ns=config.command_timeout_ns)
        self._secoc_rx = (SecOCReceiver(cmd.frame_id, config.secoc_key, pdu_length=cmd.length)
                          if config.secoc_key is not None else None)
        self._tx = {c.name: c.sender() for c in (contract.sensors, contract.chassis)}  # alive counters
        config.faults.check_messages([contract.sensors.name, contract.chassis.name])
        self._extra = self.plant.extra_series  # outputs only this plant has (recorded beside SERIES)
        self.series: dict[str, list[float]] | None = {k: [] for k in SERIES + self._extra} if config.record \
            else None
        self._fyf_demand = 0.0
        self.observers: list[Callable[[FrameRecord], None]] = []  # told of every frame the bus delivered
        self.used_from: Counter[str] = Counter()  # commands used, by the node that really sent them
        self.used_payloads: Counter[bytes] = Counter()  # on a transport every sender looks like LCC
        self.control_changes: list[tuple[int, bool]] = []  # (ns, controlled) at every change
        self.attackers: list[Attacker] = []  # attacker nodes (canhil.secure.attacks), started with this ECU
        # restbus messages not handed to the transport: an in-process channel on which no ECU receives them
        # (set by the virtual-time runner; on a real bus every frame goes out)
        self.not_handed_over: frozenset[str] = frozenset()
        # the ECU imposes a varying speed on a plant that takes it (else the plant keeps or holds it itself)
        self._speed_varies = config.scenario.accel != 0.0 and self.plant.imposed_speed
        self._next_tick_ns = 0  # when the next 1 ms tick is due (see _run_ticks)
        # what the compiled ticks need, when they can run: no time series to record, and no speed imposed tick
        # by tick (so the reference is computed from what the plant's tick_reference gives now)
        self._compiled_ticks = None if self.series is not None or self._speed_varies else (
            config.scenario.segment_rows, self.plant.tick_reference(p), self.metrics.tracking)
        self._pending = 0  # frames this ECU queued (its own, commands, injected) not yet delivered
        self._bus_may_lag = False  # set by start(): see _lagging_bus_allowed

    # -- wiring -------------------------------------------------------------------------------------------
    def start(self) -> None:
        c = self.cfg
        if self._real_time:  # the plant keeps up with the wall clock instead of catching up in bursts
            self.clock.every(c.tick_ns, self._ticks_due, priority=2)
        self.clock.every(c.sensor_period_ns, self._sample_sensors, priority=3)
        self.clock.every(c.chassis_period_ns, self._sample_chassis, priority=4)
        self._bus_may_lag = self._lagging_bus_allowed()
        if not self._bus_may_lag:
            self._schedule_restbus()
        for attacker in self.attackers:
            attacker.start()

    @property
    def receives(self) -> list[tuple[int, bool]]:
        """The (frame id, extended) pairs this ECU listens to on its transport."""
        c = self.contract.command
        return [(c.frame_id, c.extended)]

    def on_frame(self, frame: Frame) -> None:
        """A frame from the transport: only the controller's command frames enter the emulated bus."""
        codec = self.contract.by_id(frame.can_id, frame.extended)
        if codec is not self.contract.command:
            return
        self._queue(LCC, frame, codec)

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

    def _queue_own(self, codec: MessageCodec, data: bytes) -> None:
        self._queue(VDM, Frame(codec.frame_id, data, extended=codec.extended), codec)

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
            self.clock.call_at(self._ns_ceil(t), self._release_restbus, priority=1)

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
            self._apply_command(rec)  # whoever sent it: a receiver cannot tell
        else:
            self._send(rec.frame)
            if self._real_time:
                self.emit_lateness.add(max(0, self.clock.now() - self._ns_ceil(rec.end)))

    # -- the plant side -----------------------------------------------------------------------------------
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

    def _apply_command(self, rec: FrameRecord) -> None:
        """A command frame reached its end of frame: check it and, if valid, it steers the car from now on."""
        now = self.clock.now()
        self._run_ticks(now - 1)  # a tick at this instant comes after the command (as its clock event did)
        self.plant.advance_to(now / NS_PER_S)
        codec = self.contract.command
        data = rec.frame.data
        if self._secoc_rx is not None:
            data = self._secoc_rx.verify(data)
            if data is None:
                return  # counted by kind in the SecOC receiver
        status = self._cmd_rx.check(data, now)
        if not self._cmd_rx.valid:
            if not status.usable:
                self.metrics.e2e_error(codec.name, status.name)
            return
        values = codec.decode(data, check=False)
        ctrl = CtrlStatus.of(values["CtrlStatus"])
        if ctrl is None or not ctrl.applied:
            self._set_controlled(False, now)
            return
        self._last_cmd_ns = now
        self._fyf_demand = values["FyfDemand"]
        self.metrics.command(values["FyfDemand"], saturated=ctrl is CtrlStatus.SATURATED)
        self.used_from[rec.node] += 1
        self.used_payloads[data] += 1
        if rec.node == LCC:  # the real loop, not an attacker's
            delay = self._loop.command(int(values["EchoSampleTime"]), now)
            if delay is not None:
                self.loop_delay.add(delay)
        self.plant.set_steer_command(values["SteerAngleCmd"])
        self._set_controlled(True, now)

    def _set_controlled(self, on: bool, now: int) -> None:
        if on == self.controlled:
            return
        self.controlled = on
        self.control_changes.append((now, on))
        if not on:
            self.metrics.fallback_event()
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
        for data in self.cfg.faults.outgoing(codec, self._tx[codec.name], values, now):
            self._queue_own(codec, data)

    def _plant_left_range(self) -> None:
        if self.plant_event is None:
            self.plant_event = self.plant.event
            self.clock.stop()

    # -- end of run ---------------------------------------------------------------------------------------
    def finish(self) -> dict[str, Any]:
        """Bring the bus and plant up to now, return the summary."""
        self._pump()
        self._advance_plant(self.clock.now())
        summary = self.metrics.summary(self.bus.summary(self._bits_floor(self.clock.now())))
        summary["loop_delay_s"] = delay_summary(self.loop_delay)
        summary["emit_lateness_s"] = delay_summary(self.emit_lateness)
        summary["bus"] = self.cfg.preset.to_dict()
        summary["plant"] = self.cfg.plant.text
        if self.plant.event is not None:
            self.plant_event = self.plant.event
            summary["plant_event"] = self.plant_event.to_dict()
        summary["commands_used_by_sender"] = dict(self.used_from)
        if self.cfg.payload_counts:
            summary["used_payloads"] = {data.hex(): n for data, n in self.used_payloads.items()}
        rx = self._secoc_rx
        if rx is not None:
            summary["secoc"] = {"accepted": rx.accepted, "rejected": dict(rx.failures)}
        if self.bus.engine.bus_offs:
            summary["bus_off_events"] = dict(self.bus.engine.bus_offs)
        if self.attackers:
            summary["attacks"] = [a.summary() for a in self.attackers]
        return summary


SERIES = ("t", "steer_request", "steer_cmd", "steer_actual", "fyf", "fyf_demand", "vx", "vy", "r", "r_ref",
          "ay", "controlled")

