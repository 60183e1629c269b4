"""Open-loop runs: the driver's request goes straight to the steering actuator (no controller, no bus).

This is the uncontrolled car of a scenario, the baseline a controlled run is compared with, and the harness
the plant's own tests use. The request δ_sw is read again at every plant step (a zero-order hold at
``params.dt``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from canhil.errors import InputError
from canhil.vehicle.manoeuvres import Manoeuvre, yaw_rate_reference
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import Plant, PlantOutputs

OUTPUT_FIELDS = PlantOutputs._fields


Signal = Callable[[float], float]


def run_steer(params: VehicleParams, steer: Signal, duration: float, *, speed: Signal | None = None,
              sample_dt: float = 0.01) -> dict[str, np.ndarray]:
    """Simulate ``duration`` s with road-wheel demand ``steer(t)``; arrays of every PlantOutputs field.

    Samples are taken every ``sample_dt`` (rounded to a whole number of plant steps), starting at t = 0.
    The result also has ``delta_sw`` (the request) and ``r_d`` (eq. (50) at the current speed).
    """
    if not duration > 0:
        raise InputError(f"duration must be positive, got {duration!r}")
    if not sample_dt > 0:
        raise InputError(f"sample_dt must be positive, got {sample_dt!r}")
    steps = round(duration / params.dt)
    every = max(1, round(sample_dt / params.dt))
    plant = Plant(params, vx=speed(0.0) if speed else None)
    rows: list[tuple[float, ...]] = []
    for k in range(steps + 1):
        t = k * params.dt
        plant.advance_to(t)
        if speed is not None:
            plant.set_vx(speed(t))
        request = steer(t)
        plant.set_steer_command(request)
        if k % every == 0:
            out = plant.outputs()
            rows.append((*out, request, yaw_rate_reference(request, out.vx, params)))
    columns = np.array(rows).T
    return dict(zip((*OUTPUT_FIELDS, "delta_sw", "r_d"), columns, strict=True))


def run_manoeuvre(manoeuvre: Manoeuvre, params: VehicleParams | None = None, *,
                  sample_dt: float = 0.01) -> dict[str, np.ndarray]:
    """The open-loop run of a scenario, with the scenario's speed and friction applied to ``params``."""
    params = manoeuvre.params_for(params or VehicleParams())
    speed = manoeuvre.speed if manoeuvre.accel else None
    return run_steer(params, manoeuvre.steer, manoeuvre.duration, speed=speed, sample_dt=sample_dt)
