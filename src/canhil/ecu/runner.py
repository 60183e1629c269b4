"""Put the ECUs on a clock and a transport: the whole loop in virtual time, or one ECU in real time.

This is the only place that chooses the clock (virtual or wall) and the transport (a python-can interface, or
the in-process channel of virtual time); the ECU classes are the same in every mode.
"""

from __future__ import annotations

import itertools
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from canhil.bus.canfd import fd_length
from canhil.bus.frame import Frame
from canhil.bus.presets import BusPreset
from canhil.bus.session import BusSession
from canhil.bus.stats import ResponseStats
from canhil.bus.tracelog import WireWriter, open_writer
from canhil.clock import NS_PER_S, Clock, RealTimeClock, VirtualClock, ns, pending
from canhil.clock.realtime import RealtimeSettings, default_cpu, realtime_mode, rt_throttled
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract, MessageCodec
from canhil.codec.network import Network, load_network
from canhil.control.law import ControllerFile
from canhil.ecu.budget import DelayBudget, loop_delay_budget
from canhil.ecu.controller_ecu import ControllerConfig, ControllerEcu
from canhil.ecu.faults import FaultPlan
from canhil.ecu.metrics import delay_summary
from canhil.ecu.protocol import Ecu, EcuSpec
from canhil.ecu.transport import LocalChannel, LocalTransport, Transport, open_bus
from canhil.ecu.vehicle_ecu import LCC, VDM, VehicleConfig, VehicleEcu
from canhil.secure.attacks import Attacker, AttackSpec
from canhil.secure.keys import key_for
from canhil.secure.secoc import PROFILE_1
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.params import VehicleParams

if TYPE_CHECKING:
    from cantools.database import Database

_sim_ids = itertools.count()  # python-can virtual channels of this process's simulations
DEFAULT_OFFSET_S = 0.001  # the controller task runs this long after the ECU's time zero (sensors sample at zero)
LATENESS_PERIODS = 3  # default lateness bound of a real-time ECU, in controller periods
LOAD_WINDOW_S = 0.1  # bus load is reported per window of this length (and its peak over the windows)


@dataclass
class VehicleSpec:
    """Everything the vehicle ECU process needs, as plain values (the CLI fills it)."""

    scenario: Manoeuvre
    preset: BusPreset
    params: VehicleParams = field(default_factory=VehicleParams)
    faults: FaultPlan = field(default_factory=FaultPlan)
    trace: Path | None = None
    record: bool = False
    duration_s: float | None = None  # default: the scenario's duration
    sensor_period_s: float | None = None  # default: the DBC's GenMsgCycleTime
    command_timeout_s: float = 0.05
    secoc: Path | None = None  # key file: commands must be SecOC-secured (CAN FD) to be used
    attacks: tuple[AttackSpec, ...] = ()  # attacker nodes on the emulated bus
    u_max: float | None = None  # the Fyf limit of the controller it runs with (that file's u_max), if known
    payload_counts: bool = False  # the summary counts each command payload used (see canhil.ecu.attacker)

    role: ClassVar[str] = "vehicle"

    @property
    def duration_ns(self) -> int:
        return ns(self.duration_s if self.duration_s is not None else self.scenario.duration)

    def until_ns(self, duration_s: float | None) -> int:
        """A real-time run ends with the scenario unless told otherwise."""
        return self.duration_ns if duration_s is None else ns(duration_s)

    def lateness_bound_ns(self, contract: Contract) -> int:
        return LATENESS_PERIODS * _cycle_ns(contract.command, None)

    def open_trace(self) -> WireWriter | None:
        """The writer of the emulated wire (candump -L, or any python-can format by the file's suffix)."""
        return open_writer(self.trace) if self.trace is not None else None

    def build(self, clock: Clock, contract: Contract, db: Database, send: Callable[[Frame], None],
              trace: WireWriter | None) -> VehicleEcu:
        return make_vehicle(clock, contract, db, self, send, trace, self.u_max)


@dataclass
class ControllerSpec:
    controller: ControllerFile
    period_s: float | None = None  # default: LCC_Command's GenMsgCycleTime
    offset_s: float = DEFAULT_OFFSET_S
    event_triggered: bool = False
    data_timeout_s: float = 0.03
    faults: FaultPlan = field(default_factory=FaultPlan)
    secoc: Path | None = None  # key file: send the commands SecOC-secured as CAN FD frames
    payload_counts: bool = False  # the summary counts each command payload sent (see canhil.ecu.attacker)

    role: ClassVar[str] = "controller"

    def until_ns(self, duration_s: float | None) -> int | None:
        """A real-time controller runs until stopped unless told otherwise."""
        return None if duration_s is None else ns(duration_s)

    def lateness_bound_ns(self, contract: Contract) -> int:
        return LATENESS_PERIODS * _cycle_ns(contract.command, self.period_s)

    def open_trace(self) -> None:
        return None  # the vehicle ECU owns the bus and writes the wire

    def build(self, clock: Clock, contract: Contract, db: Database, send: Callable[[Frame], None],
              trace: None) -> ControllerEcu:
        return make_controller(clock, contract, self, send)


def _cycle_ns(codec: MessageCodec, override_s: float | None) -> int:
    if override_s is not None:
        return ns(override_s)
    return int(codec.cycle_time_ms or 10) * 1_000_000


def vehicle_bus(contract: Contract, db: Database | Network, preset: BusPreset) -> BusSession:
    """The bus the vehicle ECU emulates: itself (VDM), the controller (LCC) and the preset's restbus."""
    return BusSession.from_preset(preset, db, nodes=(VDM, LCC), messages_excluded=contract.names,
                                  load_window_s=LOAD_WINDOW_S)


def make_vehicle(clock: Clock, contract: Contract, db: Database | Network, spec: VehicleSpec, send: Callable,
                 trace: WireWriter | None, u_max: float | None) -> VehicleEcu:
    cfg = VehicleConfig(
        scenario=spec.scenario, params=spec.params, preset=spec.preset,
        sensor_period_ns=_cycle_ns(contract.sensors, spec.sensor_period_s),
        chassis_period_ns=_cycle_ns(contract.chassis, spec.sensor_period_s),
        command_timeout_ns=ns(spec.command_timeout_s), faults=spec.faults, record=spec.record, u_max=u_max,
        payload_counts=spec.payload_counts)
    if spec.secoc is not None:
        cfg.secoc_key = key_for(spec.secoc, contract.command.name)
    bus = vehicle_bus(contract, db, spec.preset)
    if trace is not None:
        bus.add_observer(trace)
    veh = VehicleEcu(clock, contract, cfg, send, bus)
    for attack in spec.attacks:
        veh.attackers.append(Attacker(attack, veh))
    return veh


def make_controller(clock: Clock, contract: Contract, spec: ControllerSpec, send: Callable) -> ControllerEcu:
    cfg = ControllerConfig(period_ns=_cycle_ns(contract.command, spec.period_s), offset_ns=ns(spec.offset_s),
                           event_triggered=spec.event_triggered, data_timeout_ns=ns(spec.data_timeout_s),
                           faults=spec.faults, payload_counts=spec.payload_counts)
    if spec.secoc is not None:
        cfg.secoc_key = key_for(spec.secoc, contract.command.name)
    return ControllerEcu(clock, contract, spec.controller, cfg, send)


@dataclass
class SimResult:
    summary: dict[str, Any]
    series: dict[str, list[float]] | None
    budget: DelayBudget | None = None  # of this bus and these task periods


def merge_summaries(vehicle: dict[str, Any], controller: dict[str, Any] | None) -> dict[str, Any]:
    """One run summary: the vehicle's (which owns the bus) plus the controller's receive-side findings."""
    out = dict(vehicle)
    fallbacks = dict(vehicle.get("fallback_events", {}))
    e2e = {"received_by_vehicle": vehicle.get("e2e_errors", {})}
    if controller is not None:
        fallbacks["controller"] = controller.get("fallback_events", 0)
        e2e["received_by_controller"] = controller.get("e2e_errors", {})
        out["controller"] = controller
    fallbacks.setdefault("vehicle", 0)
    out["fallback_events"] = fallbacks
    out["e2e_errors"] = e2e
    return out


def simulate(vehicle: VehicleSpec, controller: ControllerSpec, *, dbc: str | Path | None = None,
             python_can: bool = False) -> SimResult:
    """Both ECUs in one process on one virtual clock, over an in-process channel (see :class:`LocalChannel`),
    or with ``python_can`` over python-can's ``virtual`` interface (the same frames, each copied by python-can)."""
    dbc_path = dbc if dbc is not None else default_dbc_path()
    db = load_network(dbc_path)  # what the run reads of the DBC, without importing cantools
    contract = Contract.from_database(db, path=dbc_path)
    clock = VirtualClock()
    trace = vehicle.open_trace()
    with _closing(trace), ExitStack() as transports:
        if python_can:
            channel = f"canhil-sim-{os.getpid()}-{next(_sim_ids)}"
            now_s = lambda: clock.now() / NS_PER_S  # noqa: E731 - the frames' timestamps
            vt = Transport(open_bus("virtual", channel), lambda f: veh.on_frame(f), now_s)
            transports.callback(vt.close)
            ct = Transport(open_bus("virtual", channel), lambda f: ctl.on_frame(f), now_s)
            transports.callback(ct.close)
        else:
            local = LocalChannel()
            vt = local.join(lambda f: veh.on_frame(f))
            ct = local.join(lambda f: ctl.on_frame(f))
        veh = make_vehicle(clock, contract, db, vehicle, vt.send, trace, controller.controller.u_max)
        ctl = make_controller(clock, contract, controller, ct.send)
        for sender, receiver in ((vt, veh), (ct, ctl)):
            sender.accept_only(receiver.receives)
        if not python_can:  # the channel would drop the restbus frames the controller does not receive
            veh.not_handed_over = _unreceived_restbus(veh, set(ctl.receives))
        # the other side needs polling only when a frame it listens to was sent (not after every restbus frame)
        _poll_on_send(clock, vt, set(ctl.receives))
        _poll_on_send(clock, ct, set(veh.receives))
        clock.add_poller(vt.poll)
        clock.add_poller(ct.poll)
        veh.start()
        ctl.start()
        clock.run(until=vehicle.duration_ns)
        summary = merge_summaries(veh.finish(), ctl.finish())
    summary["mode"] = "virtual-time"
    summary["duration_s"] = vehicle.duration_ns / NS_PER_S
    budget = delay_budget(db, contract, vehicle, controller)
    summary["loop_delay_budget"] = budget.to_dict()
    summary["tau_max_s"] = controller.controller.tau_max
    return SimResult(summary, veh.series, budget)


def delay_budget(db: Database | Network, contract: Contract, vehicle: VehicleSpec,
                 controller: ControllerSpec) -> DelayBudget:
    """The analytical worst-case loop delay of this bus and these task periods (see :mod:`canhil.ecu.budget`)."""
    return loop_delay_budget(db, contract, vehicle.preset, sensor_period_s=vehicle.sensor_period_s,
                             controller_period_s=controller.period_s, event_triggered=controller.event_triggered,
                             secured_bytes=secured_length(contract) if controller.secoc is not None else None)


def secured_length(contract: Contract) -> int:
    """Data bytes of the SecOC-secured command frame (CAN FD): authentic PDU, freshness, MAC, padding."""
    return fd_length(contract.command.length + PROFILE_1.trailer_bytes)


def _unreceived_restbus(veh: VehicleEcu, wanted: set[tuple[int, bool]]) -> frozenset[str]:
    restbus = veh.bus.restbus
    messages = restbus.messages if restbus is not None else []
    return frozenset(m.name for m in messages if (m.can_id, m.extended) not in wanted)


def _poll_on_send(clock: VirtualClock, sender: LocalTransport | Transport, wanted: set[tuple[int, bool]]) -> None:
    def on_send(frame: Any) -> None:
        if (frame.can_id, frame.extended) in wanted:
            clock.notify_io(sender.poll)

    sender.on_send = on_send


@contextmanager
def _realtime(role: str, enabled: bool) -> Iterator[RealtimeSettings | None]:
    """The real-time mode of ``--realtime`` for one ECU's run (nothing when not enabled), said on stderr."""
    if not enabled:
        yield None
        return
    with realtime_mode(cpu=default_cpu(role)) as settings:
        print(f"canhil {role}: {settings.message()}", file=sys.stderr)
        yield settings


@contextmanager
def _closing(obj: Any) -> Iterator[Any]:
    try:
        yield obj
    finally:
        if obj is not None:
            obj.close()


@contextmanager
def stop_on_signals(clock: Clock) -> Iterator[None]:
    """SIGINT/SIGTERM stop the clock after the current event, so the ECU can finish cleanly; a second signal
    interrupts at once (KeyboardInterrupt, exit status 130) whatever the ECU is doing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    signalled = False

    def handler(signum: int, frame: Any) -> None:
        nonlocal signalled
        if signalled:
            raise KeyboardInterrupt
        signalled = True
        clock.stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    if pending.received() is not None:  # signalled while the ECU was loading: the run ends as it begins
        handler(pending.received(), None)
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def run_realtime(spec: EcuSpec, interface: str, channel: str, *,
                 time_scale: float = 1.0, duration_s: float | None = None, dbc: str | Path | None = None,
                 clock: RealTimeClock | None = None, stop: threading.Event | None = None,
                 on_ready: Callable[[], None] | None = None, busy_wait: bool = False,
                 max_lateness_s: float | None = None, realtime: bool = False) -> dict[str, Any]:
    """One ECU on the wall clock: until its spec says its run ends (the vehicle's scenario, an attack's end),
    ``duration_s``, a signal or ``stop``.

    The clock stops the run with :class:`canhil.errors.LatenessError` once an event runs more than
    ``max_lateness_s`` (default: the spec's, three controller periods for the ECUs of the loop) of emulated time
    late; the summary reports the
    lateness of every event (``lateness_s``) and the periodic tasks that overran their period.
    ``realtime`` asks Linux for a SCHED_FIFO priority, locked memory and a CPU of its own for the calling
    thread, and a CPU wake-up latency of zero (:mod:`canhil.clock.realtime`); what it refuses is said on stderr
    and in the summary, and the run goes on without it.
    """
    dbc_path = dbc if dbc is not None else default_dbc_path()
    db = load_database(dbc_path)
    contract = Contract.from_database(db, path=dbc_path)
    clock = clock or RealTimeClock(time_scale, busy=busy_wait)
    if clock.max_lateness_ns is None:
        clock.max_lateness_ns = ns(max_lateness_s) if max_lateness_s is not None else spec.lateness_bound_ns(contract)
    lateness = ResponseStats()
    clock.on_lateness = lateness.add
    trace = spec.open_trace()
    with _closing(trace), _realtime(spec.role, realtime) as settings:
        if settings is not None and settings.fifo:
            throttled = rt_throttled()
            if throttled and clock.busy:
                print(f"canhil {spec.role}: real-time: busy-waiting only the last {1e3 * clock.FIFO_SPIN_S:g} ms "
                      "before each event: this kernel stops a real-time thread that never blocks for 50 ms of every "
                      "second (sched_rt_runtime_us)", file=sys.stderr)
            clock.run_as_fifo(throttled=throttled)
        bus = open_bus(interface, channel)
        try:
            with stop_on_signals(clock) if stop is None else nullcontext():
                transport = Transport(bus, lambda f: ecu.on_frame(f), lambda: clock.now() / NS_PER_S)
                ecu: Ecu = spec.build(clock, contract, db, transport.send, trace)
                transport.accept_only(ecu.receives)
                clock.add_poller(transport.poll)
                if stop is not None:
                    clock.every(10_000_000, lambda: clock.stop() if stop.is_set() else None, priority=9)
                ecu.start()
                if on_ready is not None:
                    on_ready()
                clock.run(until=spec.until_ns(duration_s))
                summary = ecu.finish()
        finally:
            bus.shutdown()
    summary["mode"] = "real-time"
    summary["role"] = spec.role
    summary["time_scale"] = clock.time_scale
    summary["duration_s"] = clock.now() / NS_PER_S
    bound = clock.max_lateness_ns
    summary["lateness_s"] = {**delay_summary(lateness), "overruns": clock.overruns,
                             "bound_s": None if bound is None else bound / NS_PER_S}
    if settings is not None:
        summary["realtime"] = settings.to_dict()
    return summary
