"""What a run needs of its network, checked before it starts: the codec checks what a DBC can say about a map
(:meth:`canhil.codec.Contract.from_map`); this module what only the run knows: the vehicle, the manoeuvre, the
controller and the bus.

* **Ranges.** Every role's signal must carry the values the loop will put into it: an ECU saturates a value
  beyond its signal's range (it must not crash on a transient), so a narrow signal would bend the loop
  silently. What each role needs (:func:`needed_ranges`) follows from the car and the manoeuvre:

  ==================  ==================================================================================
  role                the loop needs
  ==================  ==================================================================================
  speed               the manoeuvre's speeds
  steer_request       the manoeuvre's largest steering request
  yaw_rate            1.5 × the larger of the reference's peak r_d and the car's largest yaw rate, the less
                      of μ·g/vx (the tyres' friction) and vx·tan(steer_max)/l (full lock)
  lat_accel           μ·g (no axle gives more than μ·Fz)
  front_force         μ·Fzf, the front tyres' largest force; the command's: the controller's u_max
  steer_angle         the actuator's ±steer_max
  lat_velocity        vx·tan(β) with β the kinematic side slip at full lock, atan(lr/l·tan(steer_max))
  ==================  ==================================================================================

* **The control messages fit their bus.** On the bus of the preset, with only the control messages on it,
  each must be sent within its period (its worst-case response time at most its period, the revised analysis of
  :mod:`canhil.bus.rta`): a command message the controller cannot send at its period never lets the loop run
  as designed. (The whole bus, restbus included, may still be overloaded: the run then says its loop delay is
  unbounded, as for the packaged network.)
* **The sample time does not wrap within a loop delay**, else an echo matches the wrong sample.
* **The law has its inputs.** A law that needs the lateral velocity needs ``chassis.lat_velocity``; the inner
  force loop of eq. (49), which turns the law's force demand into the steering angle, needs the measured front
  force (``chassis.front_force``) unless the command carries only the force and the vehicle closes that loop.
"""

from __future__ import annotations

import math
from typing import Any

from canhil.bus.frame import worst_bits_for
from canhil.bus.presets import BusPreset
from canhil.codec.messages import Contract
from canhil.ecu.budget import DelayBudget, loop_message_specs, response_times
from canhil.vehicle.manoeuvres import Manoeuvre, yaw_rate_reference
from canhil.vehicle.params import G, VehicleParams

YAW_HEADROOM = 1.5  # transients of the yaw rate beyond its steady-state bounds

# the map's key of each of canhil's signal names, by message (for the errors)
_KEYS = {("sensors", "YawRate"): "yaw_rate", ("sensors", "VehSpeed"): "speed",
         ("sensors", "SteerWheelReq"): "steer_request", ("sensors", "LatAccel"): "lat_accel",
         ("chassis", "FyfActual"): "front_force", ("chassis", "LatVelocity"): "lat_velocity",
         ("chassis", "SteerAngleActual"): "steer_angle", ("command", "SteerAngleCmd"): "steer_angle",
         ("command", "FyfDemand"): "front_force"}


def needed_ranges(params: VehicleParams, scenario: Manoeuvre | None,
                  u_max: float | None) -> dict[tuple[str, str], tuple[float, float, str]]:
    """(low, high, why) in SI units of each role the loop fills, by (message, canhil's signal name), for this car
    (its friction and speed: the scenario's) and manoeuvre (None: the controller side, which knows neither and
    checks only what it sends) and the controller's ``u_max`` (None: the car's)."""
    u_max = params.u_max if u_max is None else u_max
    needs: dict[tuple[str, str], tuple[float, float, str]] = {
        ("command", "SteerAngleCmd"): (-params.steer_max, params.steer_max, "the actuator's steer_max"),
        ("command", "FyfDemand"): (-u_max, u_max, "the controller's u_max"),
    }
    if scenario is None:
        return needs
    p = scenario.params_for(params)
    speeds = (scenario.speed(0.0), scenario.speed(scenario.duration))
    v_lo, v_hi = min(speeds), max(speeds)
    steer = max((abs(seg.amplitude) for seg in scenario.segments), default=0.0)
    r_ref = max(abs(yaw_rate_reference(steer, v, p)) for v in speeds)
    # the car's largest yaw rate: the tyres' friction, mu·g/vx, or at full lock the kinematic vx·tan(steer_max)/l,
    # whichever is less; over the speeds, largest where the two meet (or at the end nearest to that speed)
    lock = math.tan(p.steer_max) / p.l
    v = min(max(math.sqrt(p.mu * G / lock), v_lo), v_hi)
    yaw = YAW_HEADROOM * max(r_ref, min(p.mu * G / v, v * lock))
    slip = math.atan(p.lr / p.l * math.tan(p.steer_max))
    fzf = p.mu * p.fzf
    needs.update({
        ("sensors", "VehSpeed"): (v_lo, v_hi, "the manoeuvre's speeds"),
        ("sensors", "SteerWheelReq"): (-steer, steer, "the manoeuvre's largest steering request"),
        ("sensors", "YawRate"): (-yaw, yaw, f"{YAW_HEADROOM:g} x the larger of the reference's peak and the car's "
                                            "largest yaw rate"),
        ("sensors", "LatAccel"): (-p.mu * G, p.mu * G, "mu*g"),
        ("chassis", "FyfActual"): (-fzf, fzf, "mu*Fzf, the front tyres' largest force"),
        ("chassis", "LatVelocity"): (-v_hi * math.tan(slip), v_hi * math.tan(slip),
                                     "vx*tan of the kinematic side slip at full lock"),
        ("chassis", "SteerAngleActual"): (-p.steer_max, p.steer_max, "the actuator's steer_max"),
    })
    return needs


def check_ranges(contract: Contract, needs: dict[tuple[str, str], tuple[float, float, str]]) -> None:
    """Every role's signal covers what the loop needs (see the module); else the map's error, with both ranges."""
    for section, codec in (("sensors", contract.sensors), ("chassis", contract.chassis),
                           ("command", contract.command)):
        if codec is None:
            continue
        for name, spec in codec.by_name.items():
            need = needs.get((section, name))
            if need is None:
                continue
            lo, hi, why = need
            raw_lo, raw_hi = spec.raw_bounds()
            have_lo, have_hi = sorted((raw_lo * spec.scale + spec.offset, raw_hi * spec.scale + spec.offset))
            slack = abs(spec.scale) / 2  # a value within half a step of the range still encodes
            if have_lo <= lo + slack and have_hi >= hi - slack:
                continue
            dbc_name, factor, unit = codec.origin.get(name, (name, 1.0, spec.unit))
            own = "" if factor == 1.0 else f" ({have_lo / factor:.4g} to {have_hi / factor:.4g} {unit})"
            raise contract.roles.error(
                f"{section}.{_KEYS[(section, name)]}",
                f"signal '{dbc_name}' carries {have_lo:.4g} to {have_hi:.4g} {spec.unit}{own}, too narrow for the "
                f"{lo:.4g} to {hi:.4g} {spec.unit} the loop needs ({why})")


def check_periods(db: Any, contract: Contract, preset: BusPreset, *, sensor_period_s: float | None,
                  controller_period_s: float | None, event_triggered: bool) -> None:
    """Each control message, alone on the bus of ``preset`` with the other control messages, is sent within
    its period (see the module); else the map's error naming its period."""
    specs = loop_message_specs(db, contract, preset.replace(restbus=False), sensor_period_s=sensor_period_s,
                               controller_period_s=controller_period_s, event_triggered=event_triggered)
    if all(not spec.fd for spec in specs):
        # At worst all are released at once behind the longest: if all of them are through within the shortest
        # period (less a bit, the revised analysis' margin), none is released again before it is sent.
        bits = [worst_bits_for(spec.extended, spec.dlc) for spec in specs]
        if (sum(bits) + max(bits) + 1) / preset.bitrate <= min(spec.period_s for spec in specs):
            return
    periods = {spec.name: spec.period_s for spec in specs}
    report = response_times(specs, preset.bitrate, preset.data_bitrate)
    results = {r.name: r for r in report.results}
    load = f" (they alone load it to {100 * float(report.utilization):.0f} %)" if report.utilization >= 1 else ""
    for section, codec in (("command", contract.command), ("sensors", contract.sensors),
                           ("chassis", contract.chassis)):  # the controller's own message first
        result = results.get(codec.name) if codec is not None else None
        if result is None or result.schedulable:
            continue
        response = "unbounded" if result.wcrt_s is None else f"{1e3 * float(result.wcrt_s):.3f} ms"
        raise contract.roles.error(
            f"{section}.period_ms",
            f"message '{result.name}' ({result.dlc} bytes, {result.worst_bits} bits at worst) cannot be sent every "
            f"{1e3 * float(periods[result.name]):g} ms on bus {preset.name} ({preset.bitrate} bit/s): its "
            f"worst-case response time is {response} with only the control messages on the bus{load}")


def check_wrap(contract: Contract, budget: DelayBudget) -> None:
    """The sample time's wrap is longer than the worst-case loop delay (an echo then names one sample)."""
    if not contract.echo or not budget.bounded:
        return
    wrap_s = contract.sample_time_wrap_ms / 1000
    if budget.total_s >= wrap_s:
        name = contract.sensors.dbc_name("SampleTime")
        raise contract.roles.error("sensors.sample_time", f"signal '{name}' wraps every {1e3 * wrap_s:g} ms, "
                                                          f"within the worst-case loop delay of "
                                                          f"{1e3 * budget.total_s:.3f} ms: an echo would name "
                                                          "the wrong sample (give it more bits)")


def check_law(contract: Contract, law: str, *, needs_vy: bool, inner_kind: str | None) -> None:
    """The law's inputs are on the network (see the module). ``inner_kind``: the kind of its inner force loop,
    None when the law steers itself."""
    chassis = contract.chassis
    roles = chassis.by_name if chassis is not None else {}
    if (needs_vy or inner_kind == "inversion") and "LatVelocity" not in roles:
        why = "needs the lateral velocity vy" if needs_vy else "inverts the tyre, which needs the lateral velocity"
        raise contract.roles.error("chassis.lat_velocity" if chassis is not None else "chassis",
                                   f"law {law} {why}; the network has no chassis.lat_velocity")
    steers = "SteerAngleCmd" in contract.command.by_name
    if steers and inner_kind == "pi" and "FyfActual" not in roles:
        raise contract.roles.error(
            "chassis.front_force" if chassis is not None else "chassis",
            f"law {law} steers through the force loop of eq. (49), which needs the measured front force; the "
            "network has no chassis.front_force (or let the command carry only front_force: the vehicle then "
            "closes that loop)")
