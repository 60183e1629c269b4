"""The cost of a user's controller in the loop: a PI law written against ``canhil.hil`` against the packaged law.

1. The loop alone: the 10 s double lane change on ``loaded`` in virtual time, in this process, with the packaged
   ``hinf-tracking`` law and with the same law as a Python object (``step(t_s, inputs)`` and
   ``canhil.hil.yaw_rate_reference``: one dict of inputs and one of outputs per period, checked by the ECU).
   Required at most 2x the packaged law's CPU time, goal 1.2x.
2. What a test pays per run: ``canhil.hil.run`` of that object (1 ms series recorded, verdict, tracking floor from
   the on-disk cache) against the packaged law's loop with its series recorded (what ``canhil paper`` runs).
   Required at most 2x, goal 1.5x.

Both figures are CPU time, the best of several runs, measured in the same run as their anchor.

Usage: python benchmarks/dut.py [--quick]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

from _report import host_load, row, verdict

import canhil.hil as hil
from canhil.bus.presets import get_preset
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.dut import Dut
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.vehicle.manoeuvres import get_manoeuvre

REQUIRED, GOAL = 2.0, 1.2
RUN_REQUIRED, RUN_GOAL = 2.0, 1.5
LAW = "hinf-tracking"


class PiInPython:
    """The packaged hinf-tracking law, written as a user would write it against canhil.hil."""

    period_s = 0.01

    def __init__(self) -> None:
        cf = load_controller(default_controller_path(LAW))
        self.k_vy, self.k_r, self.k_int = cf.K
        self.u_max = cf.u_max
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, t_s: float, inputs: dict[str, float]) -> dict[str, float]:
        error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
        base = self.k_r * error
        held = base + self.k_int * self.integral
        if abs(held) < self.u_max or self.k_int * error * held < 0:
            self.integral += error * self.period_s
        return {"FyfDemand": base + self.k_int * self.integral}


def cpu_best(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def vehicle(record: bool = False) -> VehicleSpec:
    return VehicleSpec(scenario=get_manoeuvre("dlc"), preset=get_preset("loaded"), record=record, u_max=1125.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (CI)")
    args = ap.parse_args()
    repeat = 3 if args.quick else 7
    print(host_load())
    packaged = ControllerSpec(controller=load_controller(default_controller_path(LAW)))
    hil.run(PiInPython(), scenario="dlc", bus="loaded")  # warm: the floor into the cache, scipy imported
    # interleaved, so that a change of the host's load falls on both
    packaged_s = mine_s = packaged_rec_s = run_s = float("inf")
    for _ in range(repeat):
        packaged_s = min(packaged_s, cpu_best(lambda: simulate(vehicle(), packaged), 1))
        mine_s = min(mine_s, cpu_best(lambda: simulate(vehicle(), ControllerSpec(dut=Dut(PiInPython()))), 1))
        packaged_rec_s = min(packaged_rec_s, cpu_best(lambda: simulate(vehicle(record=True), packaged), 1))
        run_s = min(run_s, cpu_best(lambda: hil.run(PiInPython(), scenario="dlc", bus="loaded"), 1))
    ratio = mine_s / packaged_s
    row("the loop with a controller object (PI in Python), dlc on loaded, 10 s",
        f"{1e3 * mine_s:.1f} ms CPU, {ratio:.2f}x the packaged law ({10 / mine_s:.0f}x real time)",
        f"packaged {LAW} {1e3 * packaged_s:.1f} ms CPU", f"<= {REQUIRED:g}x", f"<= {GOAL:g}x",
        verdict(ratio, REQUIRED, GOAL, lower_is_better=True))
    ratio = run_s / packaged_rec_s
    row("canhil.hil.run of it (series, verdict, cached floor)",
        f"{1e3 * run_s:.1f} ms CPU, {ratio:.2f}x the packaged law's recorded loop",
        f"packaged {LAW} with its series {1e3 * packaged_rec_s:.1f} ms CPU", f"<= {RUN_REQUIRED:g}x",
        f"<= {RUN_GOAL:g}x", verdict(ratio, RUN_REQUIRED, RUN_GOAL, lower_is_better=True))
    print(host_load())


if __name__ == "__main__":
    main()
