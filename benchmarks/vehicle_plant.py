"""Plant cost per call pattern, against the 20x-real-time goal of a 10 s double lane change.

The vehicle ECU advances the plant on its 1 ms tick and at every bus event in between (frame ends,
commands), about 1 000-3 000 calls per simulated second, and reads the outputs at each. Every call off the
1 ms grid costs one extra (shortened) RK4 step. Budget: well under 0.1 ms of CPU per 1 ms RK4 step.
Run: python benchmarks/vehicle_plant.py [--quick]   (--quick: on and far off the grid only, for CI)
"""

from __future__ import annotations

import argparse
import time

from _report import host_load

from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plant import Plant

BUDGET_PER_STEP = 100e-6  # s
REAL_TIME_GOAL = 20.0


def instants(duration: float, off_grid_per_s: int) -> list[float]:
    """1 ms ticks plus ``off_grid_per_s`` events per second at deterministic, irregular offsets."""
    ticks = [k * 1e-3 for k in range(round(duration * 1000) + 1)]
    n = round(duration * off_grid_per_s)
    events = [(k + 0.05 + 0.9 * ((k * 7919) % 97) / 97) * duration / n for k in range(n)]
    return sorted(ticks + events)


def bench(model: str, off_grid_per_s: int) -> tuple[int, float, float]:
    """(calls, CPU seconds per RK4 step taken, plant-alone real-time factor) over the double lane change."""
    dlc = get_manoeuvre("dlc")
    params = dlc.params_for(VehicleParams(tyre_model=model))
    plant = Plant(params)
    calls = instants(dlc.duration, off_grid_per_s)
    start = time.process_time()
    for t in calls:
        plant.advance_to(t)
        plant.set_steer_command(dlc.steer(t))
        plant.outputs()
    elapsed = time.process_time() - start
    steps = len(calls) - 1  # every interval between calls is at most one step
    return len(calls), elapsed / steps, dlc.duration / elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="0 and 2000 off-grid calls per second only")
    args = ap.parse_args()
    print(host_load())
    header = ("tyre", "calls/s", "us/step", "of budget", "x real time", "share of 20x")
    print(f"{header[0]:8} {header[1]:>8} {header[2]:>8} {header[3]:>9} {header[4]:>11} {header[5]:>12}")
    for model in ("fiala", "pacejka"):
        for off_grid in (0, 2000) if args.quick else (0, 1000, 2000):
            calls, per_step, factor = bench(model, off_grid)
            share = REAL_TIME_GOAL / factor
            print(f"{model:8} {calls / 10.0:8.0f} {per_step * 1e6:8.2f} {per_step / BUDGET_PER_STEP:9.3f} "
                  f"{factor:11.0f} {share:12.1%}")
    print("'share of 20x': the fraction of the whole run's 20x-real-time CPU budget the plant uses")


if __name__ == "__main__":
    main()
