"""The CommonRoad multi-body plant (MB): a car the controllers were not designed on.

``vehicle_dynamics_mb`` of commonroad-vehicle-models (Althoff and Würsching, "CommonRoad: Vehicle Models", TU
Munich, 2020): 29 states — the sprung mass with roll and pitch, the front and rear unsprung masses on compliant
joints, four wheel speeds — and a PAC2002 Magic Formula tyre at each wheel, so the loads move between the
wheels, the body rolls and the speed is no longer imposed. Its derivatives are computed in the compiled core
(``canhil._core.MultiBody``) with the library's own operations in its order: they equal the library's Python
to the bit (a test checks it), at a tenth of its cost.

Around the library's model, as on the single-track plant:

* **Steering.** canhil's actuator (lag, rate limit, angle limit; :func:`canhil._core.actuator_step`, solved
  exactly) stays in front of the plant. The road-wheel angle is MB's state x3 and the actuator's rate is MB's
  input u1 (steering-angle velocity), which the library limits as well (``p.steering``): the two limits
  combine to the smaller rate and the smaller angle, and the actuator is given those, so the library's limit
  never cuts into a rate the actuator moves at.
* **Speed.** The longitudinal input u2 (acceleration, limited by the library's ``p.longitudinal``) comes from a
  cruise controller that holds the scenario's speed profile v_ref(t) = v0 + accel·t as a driver would:
  u2 = accel + KP·(v_ref − vx) + KI·∫(v_ref − vx), in continuous time (its integral is one more state). The
  sensors report the vx MB has, which the tyres' drag in a lane change pulls below v_ref for a while.
* **Start.** The library's ``init_mb`` straight-running state, with the sprung mass put at rest on its springs
  (its height and pitch solved from the four suspension travels being zero): ``init_mb`` leaves it at height
  0, from where it would first drop onto them.
* **Valid range.** After each step the state is checked: every number finite, vx at least :data:`MIN_VX`
  (below 0.1 m/s the library switches to a kinematic model, and its slip angles become singular on the way
  there), every wheel on the ground (tyre load above 0) and turning forwards. A step that leaves the range is
  not taken: the plant keeps its last valid state, integrates no further and reports the event with its time
  (:attr:`MultiBodyPlant.event`), and the vehicle ECU ends the run there.

Integration: fixed-step RK4 at :data:`STEP_S` = 1 ms, the last step shortened to land on an event instant, as on
the single-track plant, chosen from measured stability and error (``benchmarks/mb_integration.py``): 1e-9 rad/s
in yaw rate from the library integrated by LSODA at rtol 1e-10 in a lane change, bounded up to 10 ms steps down
to 1 m/s; the vehicle ECU's 1 ms tick stops the plant every millisecond anyway.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import NamedTuple

from canhil._core import MultiBody, TrackingStats
from canhil.errors import InputError
from canhil.vehicle.mb_params import MbParams
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import CompiledPlant, finite

STEP_S = 0.001  # RK4 step (see the module docstring)
MIN_VX = 1.0  # m/s
CRUISE_KP = 1.0  # 1/s: the speed error is halved in about 0.7 s
CRUISE_KI = 0.25  # 1/s²: with KP, a critically damped speed loop (ω = 0.5 rad/s)
_TIME_EPS = 1e-12  # as the single-track plant's

WHEELS = ("left front", "right front", "left rear", "right rear")
_EVENTS = {1: "the state is no longer finite", 2: f"the speed fell below {MIN_VX:g} m/s",
           3: "wheel lift-off ({wheel} tyre load no longer positive)", 4: "the {wheel} wheel turns backwards"}


class BodyOutputs(NamedTuple):
    """What the single-track plant has no state for: the body's roll and pitch and the four tyre loads."""

    roll: float  # rad, the library's sign: negative when a positive (leftward) steer makes it lean outwards
    pitch: float  # rad
    fz_lf: float  # tyre loads, N, the wheels named as the library names them (its "left" is the outer wheel
    # when a positive steer turns the car)
    fz_rf: float
    fz_lr: float
    fz_rr: float


class PlantEvent(NamedTuple):
    """The plant left its valid range at ``t_s``: ``what`` happened (the run ends there)."""

    t_s: float
    what: str

    def to_dict(self) -> dict[str, float | str]:
        return {"t_s": self.t_s, "what": self.what}


def initial_state(mb: MbParams, vx: float) -> list[float]:
    """Straight running at ``vx``: the library's ``init_mb`` with the sprung mass at rest on its springs."""
    from vehiclemodels.init_mb import init_mb  # the library's own initial state (a module of plain math)

    body = mb.body
    x = init_mb([0.0, 0.0, 0.0, vx, 0.0, 0.0, 0.0], SimpleNamespace(**body))
    pitch = (x[21] - x[16]) / (body["a"] + body["b"])  # front and rear suspension travel both zero
    x[8] = pitch
    x[11] = x[16] + body["a"] * pitch
    return [float(v) for v in x] + [0.0]  # and the speed controller's integral


class MultiBodyPlant(CompiledPlant):
    """MB with canhil's steering actuator and a cruise controller, integrated by fixed-step RK4 in C."""

    kind = "mb"
    imposed_speed = False  # the plant's own longitudinal dynamics follow the scenario's speed profile
    extra_series = BodyOutputs._fields

    def __init__(self, params: VehicleParams, mb: MbParams, *, vx: float, accel: float = 0.0) -> None:
        vx = finite("vx", vx)
        if vx < MIN_VX:
            raise InputError(f"vx must be at least {MIN_VX} m/s on the MB plant, got {vx!r}")
        self.params, self.mb = params, mb
        steering = mb.groups["steering"]
        self._limit = min(params.steer_max, steering["max"], -steering["min"])
        rate = min(params.steer_rate_max, steering["v_max"], -steering["v_min"])
        self._args = (mb.core_row(), params.steer_lag, rate, vx, finite("accel", accel), CRUISE_KP, CRUISE_KI,
                      MIN_VX)
        self._core = MultiBody(*self._args)
        self._core.state = initial_state(mb, vx)
        self._step = STEP_S
        self._delta_cmd = 0.0
        self._outputs = None

    @property
    def state(self) -> tuple[float, ...]:
        """MB's 29 states (the library's order) and the cruise controller's integral."""
        return self._core.state

    @state.setter
    def state(self, value: tuple[float, ...]) -> None:
        self._core.state = value
        self._outputs = None

    def copy_at(self, state: tuple[float, ...] | list[float]) -> MultiBodyPlant:
        """A plant of the same car and road in ``state`` at time 0, steering straight (to linearise it)."""
        other = object.__new__(MultiBodyPlant)
        other.__dict__.update(self.__dict__)  # the same car, road, limits and step
        other._core = MultiBody(*self._args)
        other._core.state = state
        other._delta_cmd, other._outputs = 0.0, None
        return other

    @property
    def event(self) -> PlantEvent | None:
        """Why and when the plant left its valid range, or None."""
        core = self._core
        if not core.event:
            return None
        wheel = WHEELS[core.event_wheel] if core.event_wheel >= 0 else ""
        return PlantEvent(core.event_t, _EVENTS[core.event].format(wheel=wheel))

    def set_vx(self, vx: float) -> None:
        """Not for this plant: its speed is its own (the vehicle ECU imposes one only where imposed_speed)."""
        raise InputError("the multi-body plant's speed cannot be imposed: its cruise controller holds the "
                         "scenario's speed profile")

    @staticmethod
    def tick_reference(params: VehicleParams) -> tuple[float, float]:
        """What :meth:`run_ticks` computes the reference from at each tick's speed: l and kus."""
        return params.l, params.kus

    def run_ticks(self, t_ns: int, last_ns: int, tick_ns: int, segment_rows: tuple[tuple[float, ...], ...],
                  reference: tuple[float, float], stats: TrackingStats) -> int:
        """As :meth:`canhil.vehicle.plant.Plant.run_ticks`, the reference's denominator at each tick's vx;
        it stops after a tick in which the plant left its valid range."""
        next_ns = self._core.run_ticks(t_ns, last_ns, tick_ns, STEP_S, _TIME_EPS, segment_rows, *reference, stats)
        if next_ns != t_ns:
            self._outputs = None
        return next_ns

    def body(self) -> BodyOutputs:
        return BodyOutputs(*self._core.body())

    def extra_values(self) -> tuple[float, ...]:
        """The :data:`extra_series` values now (the vehicle ECU records them beside its own series)."""
        return self._core.body()
