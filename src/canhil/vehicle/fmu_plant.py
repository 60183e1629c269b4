"""A co-simulation FMU as the plant (``--plant FILE.fmu``), on the generic adapter :class:`canhil.fmu.Fmu`.

The FMU's variables are matched to the roles below by name (an FMU output called ``YawRate`` is the yaw rate), or
by a mapping file in the format of a controller FMU's (:func:`canhil.fmu.read_mapping`)::

    [inputs]                 # role = FMU variable
    SteerRate = "ddelta"
    VehSpeed = "vx"
    [outputs]                # role = FMU variable
    YawRate = "r"
    [parameters]             # FMU variable = start value, set before initialisation
    m = 1500.0

* **Steering.** canhil's steering actuator (lag, rate and angle limit, solved exactly) stays in front of the plant,
  as on every plant, so that plants differ only in the car: the FMU takes the road-wheel angle at each step's start
  (``SteerAngleActual``) or the actuator's mean rate over the step (``SteerRate``, its angle at the step's end
  minus at its start, over the step: a model whose angle is a state, as CommonRoad's, integrates it to the
  actuator's angle at every step's end), or both. An FMU that models its own steering system takes the demand
  instead (``SteerAngleCmd``, before any limit) and then gives the angle (output ``SteerAngleActual``).
* **Speed.** An input ``VehSpeed`` is imposed: the scenario's speed, as on the single-track plant. An output
  ``VehSpeed`` is the FMU's own: it must start at the scenario's speed (canhil sets a parameter ``InitialSpeed``
  to it), and it cannot follow a scenario's acceleration.
* **Stepping.** As the compiled plants: steps of the plant step (1 ms), the last one shortened to land on the
  instant the vehicle ECU asks for (a bus event), so the FMU must take steps of varying length
  (``canHandleVariableCommunicationStepSize``). The inputs are set at each step's start and held over it
  (co-simulation's zero-order hold), the outputs read at its end.
* **Valid range.** A step that fails (the FMU's error, or its request to stop), an output that is not finite, or
  the FMU's own speed below :data:`MIN_VX`: the step is not taken, the plant keeps its last valid outputs and steps
  no further, and reports the event with its time (:attr:`FmuPlant.event`); the vehicle ECU ends the run there,
  as for the multi-body plant. What the FMU's outputs cannot give (the rear force, the slip angles, the path) is
  NaN in :class:`~canhil.vehicle.plant.PlantOutputs`: nothing the vehicle ECU sends or records reads them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

from canhil._core import TrackingStats, actuator_step, steering
from canhil.errors import FmuError, InputError
from canhil.fmu import Fmu, bind, read_mapping
from canhil.vehicle.manoeuvres import Manoeuvre
from canhil.vehicle.multibody import PlantEvent
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import PlantOutputs, finite

MIN_VX = 1.0  # m/s: the reference r_d and the plants' slip angles are singular towards standstill
_TIME_EPS = 1e-12  # as the compiled plants'
_START_SPEED_RTOL = 1e-6  # the FMU's own speed at t = 0 is the scenario's, to this fraction of it
_NAN = math.nan


class Role(NamedTuple):
    """What canhil gives an FMU plant or reads from it."""

    name: str
    table: str  # the mapping file's table: "inputs" or "outputs"
    causality: str  # its FMU variable's: "input" (set at every step), "parameter" (before initialisation), "output"
    unit: str
    meaning: str


ROLES: tuple[Role, ...] = (
    Role("SteerAngleActual", "inputs", "input", "rad", "road-wheel angle from canhil's actuator, at the step's start"),
    Role("SteerRate", "inputs", "input", "rad/s", "canhil's actuator's mean rate over the step"),
    Role("SteerAngleCmd", "inputs", "input", "rad", "road-wheel angle demanded (the FMU's own actuator follows it)"),
    Role("VehSpeed", "inputs", "input", "m/s", "the speed canhil imposes: the scenario's"),
    Role("RoadFriction", "inputs", "parameter", "1", "the scenario's road friction μ"),
    Role("InitialSpeed", "inputs", "parameter", "m/s", "the scenario's speed at t = 0"),
    Role("YawRate", "outputs", "output", "rad/s", "yaw rate (required)"),
    Role("LatAccel", "outputs", "output", "m/s²", "lateral acceleration at the centre of mass (required)"),
    Role("LatVelocity", "outputs", "output", "m/s", "lateral velocity at the centre of mass (required)"),
    Role("FyfActual", "outputs", "output", "N", "front axle lateral force (required)"),
    Role("VehSpeed", "outputs", "output", "m/s", "the FMU's own longitudinal speed"),
    Role("SteerAngleActual", "outputs", "output", "rad", "road-wheel angle (required with SteerAngleCmd)"),
)
REQUIRED = ("YawRate", "LatAccel", "LatVelocity", "FyfActual")
CANHIL_ACTUATOR = ("SteerAngleActual", "SteerRate")  # the inputs of an FMU behind canhil's actuator
_STEP_INPUTS = ("SteerAngleActual", "SteerRate", "SteerAngleCmd", "VehSpeed")  # set at every step
_OUTPUTS = {"YawRate": "r", "LatAccel": "ay", "LatVelocity": "vy", "FyfActual": "fyf", "VehSpeed": "vx",
            "SteerAngleActual": "delta"}  # role → the attribute of FmuPlant that holds its newest value


def _roles(table: str) -> dict[str, str]:
    return {r.name: r.causality for r in ROLES if r.table == table}


class FmuPlant:
    """An FMU plant behind canhil's steering actuator (or with its own), stepped between the vehicle ECU's
    instants (see the module docstring)."""

    kind = "fmu"
    extra_series: tuple[str, ...] = ()

    def __init__(self, path: str | Path, mapping: str | Path | Mapping[str, object] | None, params: VehicleParams,
                 scenario: Manoeuvre) -> None:
        table = read_mapping(mapping)
        self.params, self.name = params, Path(path).name
        self.fmu = Fmu(path, start=False)
        try:
            ins, outs = self._match(table, scenario)
            self._wire(ins, outs)
            self.fmu.start(self._start_values(ins, table, params, scenario))
            self._begin(params, scenario)
        except BaseException:
            self.fmu.close()
            raise

    # -- set-up ---------------------------------------------------------------------------------------------
    def _match(self, table: Mapping[str, object], scenario: Manoeuvre) -> tuple[dict[str, str], dict[str, str]]:
        """Role → FMU variable of its inputs and outputs, checked against the rules of the module docstring."""
        fmu, name = self.fmu, self.name
        ins = bind(fmu, table.get("inputs", {}), _roles("inputs"), table="inputs", what="a plant input")
        outs = bind(fmu, table.get("outputs", {}), _roles("outputs"), table="outputs", what="a plant output")
        have = ", ".join(sorted(fmu.names("output"))) or "none"
        for role in REQUIRED:
            if role not in outs:
                raise FmuError(f"{name}: no output for {role}: name an FMU output {role} or map one in the mapping "
                               f"file's [outputs] (its outputs: {have})")
        self.own_actuator = "SteerAngleCmd" in ins
        behind = [role for role in CANHIL_ACTUATOR if role in ins]
        if self.own_actuator and behind:
            raise FmuError(f"{name}: it takes SteerAngleCmd (its own actuator) and {behind[0]} (canhil's actuator's): "
                           "give it one of the two")
        if not self.own_actuator and not behind:
            raise FmuError(f"{name}: no steering input: name an FMU input SteerAngleActual or SteerRate (canhil's "
                           "actuator in front) or SteerAngleCmd (its own actuator), or map one in [inputs]")
        if self.own_actuator and "SteerAngleActual" not in outs:
            raise FmuError(f"{name}: with its own actuator (input SteerAngleCmd) it must give the road-wheel angle: "
                           f"name an output SteerAngleActual or map one in [outputs] (its outputs: {have})")
        self.imposed_speed = "VehSpeed" in ins
        if self.imposed_speed == ("VehSpeed" in outs):
            which = "both an input and an output" if self.imposed_speed else "neither an input nor an output"
            raise FmuError(f"{name}: VehSpeed is {which}: an input is the speed canhil imposes (the scenario's), an "
                           "output the FMU's own; it needs one of the two")
        if not self.imposed_speed and scenario.accel != 0.0:
            raise FmuError(f"{name}: its speed is its own (output VehSpeed), so it cannot follow the acceleration "
                           f"of scenario {scenario.name} ({scenario.accel:g} m/s²)")
        fed = set(ins.values()) | set(table.get("parameters", {}))
        for var in fmu.names("input"):
            if var not in fed:
                raise FmuError(f"{name}: FMU input {var!r} has no source: name it after a plant input "
                               f"({', '.join(_STEP_INPUTS)}), map it in [inputs], or hold it at a value in "
                               "[parameters]")
        if not fmu.variable_step:
            raise FmuError(f"{name}: it cannot take communication steps of varying length "
                           "(canHandleVariableCommunicationStepSize is false): canhil steps a plant to every bus event")
        return ins, outs

    def _wire(self, ins: dict[str, str], outs: dict[str, str]) -> None:
        """The value references set at every step and read after it, in a fixed order."""
        self.variables = {"inputs": dict(ins), "outputs": {role: outs[role] for role in _OUTPUTS if role in outs}}
        self._in_roles = tuple(role for role in _STEP_INPUTS if role in ins)
        self._in_refs = self.fmu.references(ins[role] for role in self._in_roles)
        self._out_roles = tuple(role for role in _OUTPUTS if role in outs)
        self._out_vars = tuple(outs[role] for role in self._out_roles)
        self._out_refs = self.fmu.references(self._out_vars)
        self._attrs = tuple(_OUTPUTS[role] for role in self._out_roles)

    def _start_values(self, ins: dict[str, str], table: Mapping[str, object], params: VehicleParams,
                      scenario: Manoeuvre) -> dict[str, float]:
        """The mapping file's [parameters], and what canhil sets from the scenario (which they may not set)."""
        parameters = dict(table.get("parameters", {}))
        start = {var: float(value) for var, value in parameters.items()}
        v0 = scenario.speed(0.0)
        for role, value in (("RoadFriction", params.mu), ("InitialSpeed", v0), ("VehSpeed", v0)):
            if role in ins:
                if ins[role] in parameters:
                    raise FmuError(f"{self.name}: mapping [parameters] sets {ins[role]!r}, which canhil sets to the "
                                   f"scenario's {role}")
                start[ins[role]] = value
        return start

    def _begin(self, params: VehicleParams, scenario: Manoeuvre) -> None:
        """Time 0: straight running at the scenario's speed, the FMU's first outputs read and checked."""
        self._step = params.dt
        self._lag, self._rate, self._limit = params.steer_lag, params.steer_rate_max, params.steer_max
        self._t = 0.0  # the FMU's time: the steps taken, summed
        self._now = 0.0  # the time the plant was asked for (a last interval within _TIME_EPS is not stepped)
        self._delta_cmd = self._target = self._actuator = 0.0
        self._event: PlantEvent | None = None
        self._outputs: PlantOutputs | None = None
        v0 = scenario.speed(0.0)
        self.vx, self.delta, self.r, self.ay, self.vy, self.fyf = v0, 0.0, 0.0, 0.0, 0.0, 0.0
        values = self._read()
        bad = self._not_finite(values)
        if bad:
            raise FmuError(f"{self.name}: after its initialisation it gives {bad}")
        self._keep(values)
        if not self.imposed_speed and abs(self.vx - v0) > _START_SPEED_RTOL * v0:
            raise FmuError(f"{self.name}: it starts at {self.vx:g} m/s, the scenario at {v0:g} m/s: give it a "
                           "parameter InitialSpeed (canhil sets it to the scenario's speed) or map one in [inputs]")

    # -- the plant interface (canhil.vehicle.plants.VehiclePlant) ------------------------------------------
    @property
    def t(self) -> float:
        """Time the plant has been advanced to, s."""
        return self._now

    @property
    def delta_cmd(self) -> float:
        """The road-wheel angle demand last set, rad."""
        return self._delta_cmd

    @property
    def event(self) -> PlantEvent | None:
        """Why and when the FMU stopped (a failed step, a value that is not finite, the speed too low), or None."""
        return self._event

    def set_steer_command(self, delta_cmd: float) -> None:
        """Road-wheel angle demand (rad), held until changed: canhil's actuator clips it to ±steer_max; an FMU with
        its own actuator gets it as it is."""
        self._delta_cmd = finite("steer command", delta_cmd)
        self._target = min(self._limit, max(-self._limit, self._delta_cmd))
        self._outputs = None

    def set_vx(self, vx: float) -> None:
        """Impose the longitudinal speed (m/s) from now on, for an FMU that takes it as its input."""
        if not self.imposed_speed:
            raise InputError(f"{self.name}: its speed is its own (output VehSpeed) and cannot be imposed")
        vx = finite("vx", vx)
        if vx < MIN_VX:
            raise InputError(f"vx must be at least {MIN_VX} m/s, got {vx!r}")
        self.vx = vx
        self._outputs = None

    def advance_to(self, t: float) -> None:
        """Step the FMU to ``t`` (s) in steps of the plant step, the last one shortened to end at ``t``; after an
        event the time moves on and the outputs stay."""
        t = finite("time", t)
        if t < self._now:
            raise InputError(f"cannot advance the plant backwards: now {self._now!r} s, asked for {t!r} s")
        dt = self._step
        while self._event is None and t - self._t > dt + _TIME_EPS:
            self._take(dt)
        h = t - self._t
        if self._event is None and h > _TIME_EPS:
            self._take(h)
        if t != self._now:
            self._now = t
            self._outputs = None

    def advance_and_sample(self, t: float, r_ref: float, stats: TrackingStats) -> None:
        """:meth:`advance_to` ``t``, then the outputs there added to ``stats`` against ``r_ref``."""
        self.advance_to(t)
        stats.add(self.r, self.vy, self.ay, self.fyf, r_ref)

    @staticmethod
    def tick_reference(params: VehicleParams) -> tuple[float, float]:
        """What :meth:`run_ticks` computes the reference from at each tick's speed: l and kus."""
        return params.l, params.kus

    def run_ticks(self, t_ns: int, last_ns: int, tick_ns: int, segment_rows: tuple[tuple[float, ...], ...],
                  reference: tuple[float, float], stats: TrackingStats) -> int:
        """The vehicle ECU's ticks while a controller steers, as the compiled plants' ``run_ticks`` (here in Python:
        the FMU's own step costs far more than the loop); it stops after a tick in which an event came."""
        l, kus = reference
        while t_ns <= last_ns:
            t = t_ns / 1_000_000_000
            vx = self.vx
            self.advance_and_sample(t, vx * steering(segment_rows, t) / (l * (1.0 + kus * vx * vx)), stats)
            t_ns += tick_ns
            if self._event is not None:
                break
        return t_ns

    def outputs(self) -> PlantOutputs:
        """The newest outputs (cached until the time, the command or the speed changes)."""
        if self._outputs is None:
            self._outputs = PlantOutputs(self._now, self.vx, self.vy, self.r, self.ay, self.fyf, _NAN, self.delta,
                                         self._delta_cmd, _NAN, _NAN, _NAN, _NAN, _NAN)
        return self._outputs

    def extra_values(self) -> tuple[float, ...]:
        return ()

    def close(self) -> None:
        """Free the FMU and its extracted files (idempotent)."""
        self.fmu.close()

    # -- inside ---------------------------------------------------------------------------------------------
    def _take(self, h: float) -> None:
        """One communication step of ``h`` seconds from the FMU's time, or the event that ends the stepping."""
        start = self._actuator
        end = start if self.own_actuator else actuator_step(start, self._target, h, self._lag, self._rate)
        given = {"SteerAngleActual": start, "SteerRate": (end - start) / h, "SteerAngleCmd": self._delta_cmd,
                 "VehSpeed": self.vx}
        fmu = self.fmu
        try:
            fmu.set_reals(self._in_refs, [given[role] for role in self._in_roles])
            fmu.do_step(self._t, h)
            values = self._read()
        except FmuError as exc:  # the adapter's one line, without the path the summary names already
            self._event = PlantEvent(self._t + h, f"the FMU stopped: {str(exc).removeprefix(f'{fmu.path}: ')}")
            return
        bad = self._not_finite(values)
        if bad:
            self._event = PlantEvent(self._t + h, f"the FMU gave {bad}")
            return
        if not self.imposed_speed and values[self._out_roles.index("VehSpeed")] < MIN_VX:
            self._event = PlantEvent(self._t + h, f"the speed fell below {MIN_VX:g} m/s")
            return
        self._t += h
        self._actuator = end
        self._keep(values)

    def _read(self) -> list[float]:
        return self.fmu.get_reals(self._out_refs)

    def _keep(self, values: list[float]) -> None:
        for attr, value in zip(self._attrs, values):
            setattr(self, attr, value)
        if not self.own_actuator and "SteerAngleActual" not in self._out_roles:
            self.delta = self._actuator  # the road-wheel angle is the actuator's
        self._outputs = None

    def _not_finite(self, values: list[float]) -> str:
        """'nan for YawRate (variable 'r')' for the first value that is not a finite number, else ''."""
        for role, var, value in zip(self._out_roles, self._out_vars, values):
            if not math.isfinite(value):
                return f"{value!r} for {role} (variable {var!r})"
        return ""
