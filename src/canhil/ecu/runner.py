"""Put the ECUs on a clock and a transport: the whole loop in virtual time, or (with
:mod:`canhil.ecu.realtime_runner`) one ECU in real time.

These two modules are the only places that choose the clock (virtual or wall) and the transport (a python-can
interface, or the in-process channel of virtual time); the ECU classes are the same in every mode.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

from canhil.bus.canfd import fd_length
from canhil.bus.frame import Frame
from canhil.bus.presets import WIRE, WIRE_NOT_EMULATED, BusPreset
from canhil.bus.session import BusSession
from canhil.bus.tracelog import WireWriter, open_writer
from canhil.clock import NS_PER_S, Clock, VirtualClock, ns
from canhil.codec.messages import Contract, MessageCodec
from canhil.codec.network import Network, open_network
from canhil.codec.roles import RoleMap
from canhil.control.law import ControllerFile
from canhil.ecu.budget import DelayBudget, loop_delay_budget
from canhil.ecu.controller_ecu import ControllerConfig, ControllerEcu
from canhil.ecu.dut import Dut, DutLaw
from canhil.ecu.faults import FaultPlan
from canhil.ecu.laws import Law, PackagedLaw
from canhil.ecu.network_check import check_law, check_periods, check_ranges, check_wrap, needed_ranges
from canhil.ecu.timeouts import data_timeout_ns
from canhil.ecu.transport import LocalChannel, LocalTransport, Transport, open_bus
from canhil.ecu.vehicle_ecu import LCC, VDM, VehicleConfig, VehicleEcu
from canhil.ecu.wire import WireVehicleEcu
from canhil.errors import InputError
from canhil.record import Record
from canhil.secure.attacks import Attacker, AttackSpec
from canhil.secure.keys import KeyFile
from canhil.secure.secoc import PROFILE_1
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import ST, PlantSpec

if TYPE_CHECKING:
    from cantools.database import Database

_sim_ids = itertools.count()  # python-can virtual channels of this process's simulations
DEFAULT_OFFSET_S = 0.001  # the controller task runs this long after the ECU's time zero (sensors sample at zero)
LATENESS_PERIODS = 3  # default lateness bound of a real-time ECU, in controller periods
LOAD_WINDOW_S = 0.1  # bus load is reported per window of this length (and its peak over the windows)


class VehicleSpec(Record):
    """Everything the vehicle ECU process needs, as plain values (the CLI fills it)."""

    __slots__ = _fields = ("scenario", "preset", "params", "faults", "trace", "record", "duration_s",
                           "sensor_period_s", "command_timeout_s", "secoc", "attacks", "u_max", "payload_counts",
                           "plant")
    scenario: Manoeuvre
    preset: BusPreset | None  # None: a real bus, with its own timing (canhil.ecu.wire); real time only
    params: VehicleParams
    faults: FaultPlan
    trace: Path | None
    record: bool
    duration_s: float | None  # default: the scenario's duration
    sensor_period_s: float | None  # default: the DBC's GenMsgCycleTime
    command_timeout_s: float
    secoc: KeyFile | None  # keys: commands must be SecOC-secured (CAN FD) to be used
    attacks: tuple[AttackSpec, ...]  # attacker nodes on the emulated bus
    u_max: float | None  # the Fyf limit of the controller it runs with (that file's u_max), if known
    payload_counts: bool  # the summary counts each command payload used (see canhil.ecu.attacker)
    plant: PlantSpec  # which plant runs (canhil.vehicle.plants; default: the single-track plant)

    def __init__(self, scenario: Manoeuvre, preset: BusPreset | None, params: VehicleParams | None = None,
                 faults: FaultPlan | None = None, trace: Path | None = None, record: bool = False,
                 duration_s: float | None = None, sensor_period_s: float | None = None,
                 command_timeout_s: float = 0.05, secoc: KeyFile | None = None, attacks: tuple[AttackSpec, ...] = (),
                 u_max: float | None = None, payload_counts: bool = False, plant: PlantSpec = ST) -> None:
        self._assign(locals())
        if params is None:
            self.params = VehicleParams()
        if faults is None:
            self.faults = FaultPlan()

    role: ClassVar[str] = "vehicle"

    @property
    def bus_name(self) -> str:
        """The preset's name, or ``wire`` for a real bus's own timing."""
        return WIRE if self.preset is None else self.preset.name

    @property
    def duration_ns(self) -> int:
        return ns(self.duration_s if self.duration_s is not None else self.scenario.duration)

    def until_ns(self, duration_s: float | None) -> int:
        """A real-time run ends with the scenario unless told otherwise."""
        return self.duration_ns if duration_s is None else ns(duration_s)

    def lateness_bound_ns(self, contract: Contract) -> int:
        return LATENESS_PERIODS * _cycle_ns(contract.command, None)

    def check(self, db: Database | Network, contract: Contract, controller_period_s: float | None = None,
              event_triggered: bool = False) -> None:
        """What this run needs of the network (:mod:`canhil.ecu.network_check`): the ranges of what the vehicle
        sends (the command's are the controller's to check), and every control message sent within its period on
        this bus (an emulated one)."""
        needs = needed_ranges(self.params, self.scenario, self.u_max)
        check_ranges(contract, {key: need for key, need in needs.items() if key[0] != "command"})
        if self.preset is not None:  # on the wire, the real bus's own timing
            check_periods(db, contract, self.preset, sensor_period_s=self.sensor_period_s,
                          controller_period_s=controller_period_s, event_triggered=event_triggered)

    def open_trace(self) -> WireWriter | None:
        """The writer of the wire (candump -L, or any python-can format by the file's suffix)."""
        return open_writer(self.trace) if self.trace is not None else None

    def build(self, clock: Clock, contract: Contract, db: Database, send: Callable[[Frame], None],
              trace: WireWriter | None) -> VehicleEcu:
        return make_vehicle(clock, contract, db, self, send, trace, self.u_max)


class ControllerSpec(Record):
    """Everything the controller ECU process needs, as plain values (the CLI fills it).

    The law is a controller file's (``controller``) or the user's controller object (``dut``), whose own
    ``period_s`` is then the task period."""

    __slots__ = _fields = ("controller", "period_s", "offset_s", "event_triggered", "data_timeout_s", "faults",
                           "secoc", "payload_counts", "dut", "sensor_period_s")
    controller: ControllerFile | None  # None: the DUT runs
    period_s: float | None  # default: LCC_Command's GenMsgCycleTime (the DUT's period_s when it runs)
    offset_s: float
    event_triggered: bool
    data_timeout_s: float | None  # default: 3 sensor periods, at least 30 ms (see canhil.ecu.timeouts)
    faults: FaultPlan
    secoc: KeyFile | None  # keys: send the commands SecOC-secured as CAN FD frames
    payload_counts: bool  # the summary counts each command payload sent (see canhil.ecu.attacker)
    dut: Dut | None  # the user's controller (canhil.hil), instead of a controller file
    sensor_period_s: float | None  # the period the sensor frames come at; default: VDM_Sensors' GenMsgCycleTime

    def __init__(self, controller: ControllerFile | None = None, period_s: float | None = None,
                 offset_s: float = DEFAULT_OFFSET_S, event_triggered: bool = False,
                 data_timeout_s: float | None = None, faults: FaultPlan | None = None, secoc: KeyFile | None = None,
                 payload_counts: bool = False, dut: Dut | None = None, sensor_period_s: float | None = None) -> None:
        self._assign(locals())
        if faults is None:
            self.faults = FaultPlan()
        if (controller is None) == (dut is None):
            raise InputError("a controller ECU runs either a controller file or a controller object (dut)")
        if dut is not None:
            if period_s is not None and period_s != dut.period_s:
                raise InputError(f"controller {dut.name} runs at its own period_s ({dut.period_s:g} s), "
                                 f"not {period_s:g} s")
            self.period_s = dut.period_s

    role: ClassVar[str] = "controller"

    @property
    def u_max(self) -> float:
        """The |Fyf| limit the controller ECU clamps to (N)."""
        return self.dut.u_max if self.dut is not None else self.controller.u_max

    @property
    def tau_max(self) -> float | None:
        """The loop delay the law was designed for (s); None for a controller object, which does not say."""
        return None if self.controller is None else self.controller.tau_max

    def until_ns(self, duration_s: float | None) -> int | None:
        """A real-time controller runs until stopped unless told otherwise."""
        return None if duration_s is None else ns(duration_s)

    def lateness_bound_ns(self, contract: Contract) -> int | None:
        """Three periods for a packaged law; none for a controller object: a step that takes long is its overrun
        (recorded as its fault, and the vehicle falls back), not a host that cannot keep up."""
        if self.dut is not None:
            return None
        return LATENESS_PERIODS * _cycle_ns(contract.command, self.period_s)

    def check(self, db: Database | Network, contract: Contract) -> None:
        """What this controller needs of the network (:mod:`canhil.ecu.network_check`): a controller file's law
        its inputs, and every controller the ranges of what it sends. (A controller object's inputs are not
        known before it runs: it gets what the network has.)"""
        if self.dut is not None:
            needs = needed_ranges(self.dut.vehicle, None, self.dut.u_max)
            del needs["command", "FyfDemand"]  # its u_max against the demand's range: DutLaw says so in its words
            check_ranges(contract, needs)
            return
        cf = self.controller
        check_law(contract, cf.law, needs_vy=cf.needs_vy, inner_kind=cf.inner.get("kind"))
        check_ranges(contract, needed_ranges(VehicleParams.from_dict(cf.vehicle), None, cf.u_max))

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
                 trace: WireWriter | None, u_max: float | None) -> VehicleEcu | WireVehicleEcu:
    """The vehicle ECU of ``spec``: on the emulated bus of its preset, or on the wire when it has none."""
    chassis = contract.chassis if contract.chassis is not None else contract.sensors  # (no chassis: not sent)
    cfg = VehicleConfig(
        scenario=spec.scenario, params=spec.params, preset=spec.preset,
        sensor_period_ns=_cycle_ns(contract.sensors, spec.sensor_period_s),
        chassis_period_ns=_cycle_ns(chassis, spec.sensor_period_s),
        command_timeout_ns=ns(spec.command_timeout_s), faults=spec.faults, record=spec.record, u_max=u_max,
        payload_counts=spec.payload_counts, plant=spec.plant)
    if spec.secoc is not None:
        cfg.secoc_key = spec.secoc.key(contract.command.name)
    if spec.preset is None:
        if spec.attacks:
            raise InputError("attacker nodes are nodes of the emulated bus: on the wire, start an attacker "
                             "process (canhil attack run)")
        return WireVehicleEcu(clock, contract, cfg, send, trace)
    bus = vehicle_bus(contract, db, spec.preset)
    if trace is not None:
        bus.add_observer(trace)
    veh = VehicleEcu(clock, contract, cfg, send, bus)
    for attack in spec.attacks:
        veh.attackers.append(Attacker(attack, veh))
    return veh


def make_controller(clock: Clock, contract: Contract, spec: ControllerSpec, send: Callable) -> ControllerEcu:
    timeout_ns = data_timeout_ns(_cycle_ns(contract.sensors, spec.sensor_period_s)) if spec.data_timeout_s is None \
        else ns(spec.data_timeout_s)
    cfg = ControllerConfig(period_ns=_cycle_ns(contract.command, spec.period_s), offset_ns=ns(spec.offset_s),
                           event_triggered=spec.event_triggered, data_timeout_ns=timeout_ns,
                           faults=spec.faults, payload_counts=spec.payload_counts)
    if spec.secoc is not None:
        cfg.secoc_key = spec.secoc.key(contract.command.name)
    law: Law = PackagedLaw(spec.controller) if spec.dut is None else \
        DutLaw(spec.dut, contract, clock.now, cfg.period_ns)
    return ControllerEcu(clock, contract, law, cfg, send)


class SimResult(NamedTuple):
    """A simulation's summary, its recorded series (when asked for) and the analytical loop-delay budget."""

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
             network: RoleMap | str | Path | None = None, python_can: bool = False,
             attach: Callable[[VirtualClock, VehicleEcu], None] | None = None) -> SimResult:
    """Both ECUs in one process on one virtual clock, over an in-process channel (see :class:`LocalChannel`),
    or with ``python_can`` over python-can's ``virtual`` interface (the same frames, each copied by python-can).
    ``attach`` is shown the clock and the vehicle ECU before they start (a live view's tap).

    ``network``: the network map (a file or a loaded one; None: the packaged network), on ``dbc`` if given. What
    the run needs of it is checked before it starts (:meth:`VehicleSpec.check`, :meth:`ControllerSpec.check`)."""
    if vehicle.preset is None:
        raise InputError(WIRE_NOT_EMULATED)
    db, contract = open_network(network, dbc)  # what the run reads of the DBC, without importing cantools
    vehicle.check(db, contract, controller.period_s, controller.event_triggered)
    controller.check(db, contract)
    budget = delay_budget(db, contract, vehicle, controller)
    check_wrap(contract, budget)
    clock = VirtualClock()
    trace = vehicle.open_trace()
    with closing_if_any(trace), ExitStack() as transports:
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
        veh = make_vehicle(clock, contract, db, vehicle, vt.send, trace, controller.u_max)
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
        if attach is not None:
            attach(clock, veh)
        veh.start()
        ctl.start()
        clock.run(until=vehicle.duration_ns)
        summary = merge_summaries(veh.finish(), ctl.finish())
    summary["mode"] = "virtual-time"
    summary["duration_s"] = vehicle.duration_ns / NS_PER_S if veh.plant_event is None else clock.now() / NS_PER_S
    summary["loop_delay_budget"] = budget.to_dict()
    summary["tau_max_s"] = controller.tau_max
    return SimResult(summary, veh.series, budget)


def delay_budget(db: Database | Network, contract: Contract, vehicle: VehicleSpec,
                 controller: ControllerSpec) -> DelayBudget:
    """The analytical worst-case loop delay of this bus and these task periods (see :mod:`canhil.ecu.budget`)."""
    return loop_delay_budget(db, contract, vehicle.preset, sensor_period_s=vehicle.sensor_period_s,
                             controller_period_s=controller.period_s, event_triggered=controller.event_triggered,
                             secured_bytes=secured_length(contract) if controller.secoc is not None else None)


def loop_budget(vehicle: VehicleSpec, controller: ControllerSpec | None = None, *,
                dbc: str | Path | None = None, network: RoleMap | str | Path | None = None) -> DelayBudget:
    """The worst-case loop delay of a run, before it starts (a vehicle ECU alone assumes the controller's
    defaults: the DBC's cycle, time-triggered)."""
    db, contract = open_network(network, dbc)
    return loop_delay_budget(db, contract, vehicle.preset, sensor_period_s=vehicle.sensor_period_s,
                             controller_period_s=controller.period_s if controller is not None else None,
                             event_triggered=controller is not None and controller.event_triggered,
                             secured_bytes=secured_length(contract) if vehicle.secoc is not None else None)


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
def closing_if_any(obj: Any) -> Iterator[Any]:
    """``obj``, closed on the way out unless it is None (a run without a trace file)."""
    try:
        yield obj
    finally:
        if obj is not None:
            obj.close()
