"""How the multi-body plant is integrated: stability and error of each method and step, measured.

1. Error: the paper's car in MB form through the manoeuvres (the road-wheel demand changed every 10 ms), RK4
   at 0.25 ... 5 ms (the compiled plant, its step given directly) and Heun and explicit Euler at 1 ms (in Python
   over the compiled derivatives, which equal the library's), against the library's ``vehicle_dynamics_mb``
   integrated by scipy's LSODA at rtol 1e-10 (and Radau, to show the reference's own error); the largest
   differences in yaw rate, vy, vx and roll over the run.
2. Stability: straight running from a small yaw-rate kick at low speeds, where the wheel-spin modes are the
   stiffest (their eigenvalue grows as 1/vx): does the method stay bounded for 3 s?

The plant's choice (canhil.vehicle.multibody.STEP_S) is RK4 at 1 ms. Measured here: RK4 converges at its fourth
order (16x per halving) until it meets the reference's own error (Radau and LSODA differ by ~1e-10), and it is
1e-9 rad/s in yaw rate from the reference at 1 ms; it stays bounded up to a 10 ms step at every speed down to the
valid range's 1 m/s, and not at 20 ms. Heun at 1 ms costs half as much and is 6e-6 rad/s off, Euler 3e-4 rad/s:
accurate enough for the loop, but the vehicle ECU stops the plant every millisecond anyway (its 1 ms tick),
so no step longer than 1 ms is ever taken, and at 1 ms RK4's cost leaves the emulation within its speed goal
(benchmarks/mb_plant.py): the step and method are the single-track plant's.

Usage: python benchmarks/mb_integration.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from _report import host_load
from canhil._core import actuator_step, mb_derivatives

from canhil.vehicle.manoeuvres import MANOEUVRES
from canhil.vehicle.mb_library import reference_run
from canhil.vehicle.mb_params import mb_params
from canhil.vehicle.multibody import CRUISE_KI, CRUISE_KP, MultiBodyPlant
from canhil.vehicle.params import VehicleParams

COLUMNS = {"r (rad/s)": 5, "vy (m/s)": 10, "vx (m/s)": 3, "roll (rad)": 6}
RK4_STEPS_MS = (0.25, 0.5, 1.0, 2.0, 5.0)


def make(vehicle: VehicleParams, vx: float) -> MultiBodyPlant:
    return MultiBodyPlant(vehicle, mb_params("paper", vehicle), vx=vx)


def commands(name: str, period: float = 0.01) -> list[tuple[float, float]]:
    man = MANOEUVRES[name]
    return [(k * period, man.steer(k * period)) for k in range(round(man.duration / period) + 1)]


def low_order(plant: MultiBodyPlant, t_end: float, h: float, method: str) -> None:
    """Heun or Euler over the compiled derivatives, the actuator solved exactly as in the plant."""
    core, row = plant._core, plant.mb.core_row()
    x, t = list(plant.state), plant.t

    def f(time: float, s: list[float]) -> list[float]:
        v_error = core.v0 + core.accel * time - s[3]
        rate = max(-core.steer_rate, min(core.steer_rate, (core.target - s[2]) / core.steer_lag))
        u2 = core.accel + CRUISE_KP * v_error + CRUISE_KI * s[29]
        return [*mb_derivatives(row, s[:29], rate, u2), v_error]

    while t < t_end - 1e-12:
        step = min(h, t_end - t)
        d1 = actuator_step(x[2], core.target, step, core.steer_lag, core.steer_rate)
        k1 = f(t, x)
        if method == "euler":
            x = [a + step * b for a, b in zip(x, k1)]
        else:
            x2 = [a + step * b for a, b in zip(x, k1)]
            x2[2] = d1
            k2 = f(t + step, x2)
            x = [a + 0.5 * step * (b + c) for a, b, c in zip(x, k1, k2)]
        x[2] = d1
        t += step
        if not all(math.isfinite(v) for v in x) or x[3] < 0.5:
            break
    plant.state, plant._core.t = x, t_end


def run(plant: MultiBodyPlant, steps: list[tuple[float, float]], method: str, h: float) -> np.ndarray:
    out = []
    for t, demand in steps:
        if method == "rk4":
            plant._core.advance(t, h, 1e-12)
        else:
            low_order(plant, t, h, method)
        out.append(plant.state)
        plant.set_steer_command(demand)
    return np.array(out)


def errors(name: str) -> None:
    man = MANOEUVRES[name]
    vehicle = man.params_for(VehicleParams())
    steps = commands(name)
    started = time.perf_counter()
    ref = np.array([s for _, s in reference_run(make(vehicle, man.vx), steps)])
    ref_s = time.perf_counter() - started
    radau = np.array([s for _, s in reference_run(make(vehicle, man.vx), steps, method="Radau")])
    print(f"\n{man.title} ({man.duration:g} s; reference LSODA rtol 1e-10 in {ref_s:.1f} s): largest |difference|")
    print(f"{'method':22} " + " ".join(f"{c:>12}" for c in COLUMNS) + "   CPU s")

    def show(label: str, states: np.ndarray, cpu: float | None) -> None:
        diffs = " ".join(f"{np.abs(states[:, i] - ref[:, i]).max():12.2e}" for i in COLUMNS.values())
        print(f"{label:22} {diffs}   " + ("" if cpu is None else f"{cpu:.3f}"))

    show("Radau rtol 1e-10", radau, None)
    for h_ms in RK4_STEPS_MS:
        t0 = time.process_time()
        states = run(make(vehicle, man.vx), steps, "rk4", h_ms / 1000)
        show(f"RK4 {h_ms:g} ms (compiled)", states, time.process_time() - t0)
    for method in ("heun", "euler"):
        t0 = time.process_time()
        states = run(make(vehicle, man.vx), steps, method, 0.001)
        show(f"{method} 1 ms (Python)", states, None)


def stability(speeds: tuple[float, ...]) -> None:
    print("\nstability: straight running from a 0.01 rad/s yaw-rate kick, 3 s; bounded (yes) or not")
    cases = [("rk4", h) for h in (0.001, 0.005, 0.01, 0.02)] + [("heun", h) for h in (0.001, 0.005)] \
        + [("euler", h) for h in (0.001, 0.005)]
    print(f"{'speed':>8} " + " ".join(f"{m} {1e3 * h:g} ms".rjust(14) for m, h in cases))
    vehicle = VehicleParams()
    for vx in speeds:
        cells = []
        for method, h in cases:
            plant = make(vehicle, vx)
            state = list(plant.state)
            state[5] = 0.01
            plant.state = state
            if method == "rk4":
                plant._core.advance(3.0, h, 1e-12)
            else:
                low_order(plant, 3.0, h, method)
            s = plant.state
            ok = plant.event is None and all(math.isfinite(v) for v in s) and abs(s[5]) < 1.0
            cells.append("yes" if ok else "NO")
        print(f"{vx:6g} m/s " + " ".join(c.rjust(14) for c in cells))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the single lane change only, three speeds")
    args = ap.parse_args()
    print(host_load())
    for name in ("slc",) if args.quick else ("slc", "dlc", "step"):
        errors(name)
    stability((1.5, 5.0, 30.0) if args.quick else (1.2, 1.5, 2.0, 5.0, 10.0, 30.0))


if __name__ == "__main__":
    main()
