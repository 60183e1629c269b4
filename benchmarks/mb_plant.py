"""Speed of the multi-body plant: its compiled RK4 step against the library's own Python, and the whole loop.

1. One RK4 step of MB (four derivative evaluations) in the compiled core, against the same step over the
   library's ``vehicle_dynamics_mb`` in Python (the anchor, measured in the same run).
2. ``canhil sim --scenario dlc --bus loaded --plant mb`` as a fresh process (start-up included), as a multiple of
   real time (required >= 25x, goal >= 40x), beside the same run on the single-track plant and what the run's
   plant steps would cost at the library's Python speed.

Usage: python benchmarks/mb_plant.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import time

from _report import CANHIL, best_child, compile_bytecode, host_load, row, verdict

from canhil.vehicle.mb_library import library_derivatives
from canhil.vehicle.mb_params import mb_params
from canhil.vehicle.multibody import CRUISE_KI, CRUISE_KP, STEP_S, MultiBodyPlant
from canhil.vehicle.params import VehicleParams

SIM_SECONDS = 10.0
REQUIRED, GOAL = 25.0, 40.0  # x real time, wall, start-up included


def compiled_step_s(seconds: float) -> float:
    """CPU seconds per compiled RK4 step over ``seconds`` of a steady turn (best of three)."""
    vehicle = VehicleParams()
    best = float("inf")
    for _ in range(3):
        plant = MultiBodyPlant(vehicle, mb_params("paper", vehicle), vx=30.0)
        plant.set_steer_command(0.005)
        t0 = time.process_time()
        plant._core.advance(seconds, STEP_S, 1e-12)
        best = min(best, (time.process_time() - t0) / round(seconds / STEP_S))
    return best


def library_step_s(steps: int) -> float:
    """CPU seconds per RK4 step of the same plant over the library's Python derivatives."""
    vehicle = VehicleParams()
    plant = MultiBodyPlant(vehicle, mb_params("paper", vehicle), vx=30.0)
    f = library_derivatives(plant.mb)
    x, h = list(plant.state), STEP_S

    def stage(s: list[float]) -> list[float]:
        v_error = 30.0 - s[3]
        return [*f(s[:29], [0.0, CRUISE_KP * v_error + CRUISE_KI * s[29]]), v_error]

    t0 = time.process_time()
    for _ in range(steps):
        k1 = stage(x)
        k2 = stage([a + 0.5 * h * b for a, b in zip(x, k1)])
        k3 = stage([a + 0.5 * h * b for a, b in zip(x, k2)])
        k4 = stage([a + h * b for a, b in zip(x, k3)])
        x = [a + h / 6 * (b + 2 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
    return (time.process_time() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one run of each command, fewer library steps")
    args = ap.parse_args()
    print(host_load())
    compile_bytecode()
    compiled = compiled_step_s(2.0 if args.quick else 10.0)
    library = library_step_s(100 if args.quick else 1000)
    row("MB RK4 step, compiled", f"{1e6 * compiled:.2f} us", f"the library's Python: {1e6 * library:.0f} us "
        f"({library / compiled:.0f}x slower)", "-", "-", "-")
    repeat = 1 if args.quick else 5
    cmd = [*CANHIL, "sim", "--scenario", "dlc", "--bus", "loaded", "--json"]
    st_wall, st_cpu, _ = best_child([*cmd, "--plant", "st"], repeat)
    wall, cpu, out = best_child([*cmd, "--plant", "mb"], repeat)
    summary = json.loads(out)
    assert summary["plant"] == "mb:paper" and "plant_event" not in summary
    steps = SIM_SECONDS / STEP_S * 1.1  # each 1 ms tick, and about one more step per 10 ms for the commands
    in_python = SIM_SECONDS / (wall + steps * (library - compiled))
    row("canhil sim --scenario dlc --bus loaded --plant mb (10 s), incl. start-up",
        f"{SIM_SECONDS / wall:.1f}x real time by wall ({wall:.3f} s), {SIM_SECONDS / cpu:.1f}x by CPU ({cpu:.3f} s)",
        f"--plant st {SIM_SECONDS / st_wall:.1f}x by wall ({st_wall:.3f} s), {SIM_SECONDS / st_cpu:.1f}x by CPU; "
        f"with the library's Python step {in_python:.1f}x", f">= {REQUIRED:g}x", f">= {GOAL:g}x",
        verdict(SIM_SECONDS / wall, REQUIRED, GOAL))
    print(host_load())


if __name__ == "__main__":
    main()
