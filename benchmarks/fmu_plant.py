"""Speed of an FMU plant: a virtual-time run on it against the same run on the single-track plant.

The FMU is canhil's single-track plant written again in Python and exported by pythonfmu
(``tests/data/fmus/single_track.py``, the FMU the tests check against ``--plant st``), so both runs compute the
same car and the difference is what an FMU plant costs:

1. The anchor: one ``do_step`` of that FMU's own Python (one RK4 step of the car), called directly, without FMI.
2. One communication step through canhil's FMU adapter (fmpy: set the inputs, ``fmi2DoStep``, get the outputs),
   the FMU's own Python included.
3. ``canhil sim --scenario dlc --bus loaded --plant SingleTrack.fmu`` (10 s) as a fresh process, start-up included,
   as a multiple of real time, beside ``--plant st``: no requirement (the FMU's own cost is what it is), the
   ratio and the steps' share of the run are the figures.

Usage: python benchmarks/fmu_plant.py [--quick]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _report import CANHIL, best_child, compile_bytecode, host_load, row

from canhil.fmu import Fmu

SOURCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "fmus" / "single_track.py"
SIM_SECONDS = 10.0
STEPS = 11_000  # the plant's steps in the run: one per 1 ms tick, and about one more per 10 ms for the commands


def own_step_s(n: int) -> float:
    """CPU seconds of one do_step of the FMU's own Python (best of three)."""
    spec = importlib.util.spec_from_file_location("single_track_fmu", SOURCE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    best = float("inf")
    for _ in range(3):
        car = module.SingleTrack(instance_name="benchmark")
        car.exit_initialization_mode()
        car.SteerAngleCmd = 0.01
        t0 = time.process_time()
        for k in range(n):
            car.do_step(k * 1e-3, 1e-3)
        best = min(best, (time.process_time() - t0) / n)
    return best


def adapter_step_s(fmu_path: Path, n: int) -> float:
    """CPU seconds of one communication step through canhil.fmu (set, doStep, get), best of three."""
    best = float("inf")
    with Fmu(fmu_path) as fmu:
        ins = fmu.references(["SteerAngleCmd", "VehSpeed"])
        outs = fmu.references(["YawRate", "LatAccel", "LatVelocity", "FyfActual", "SteerAngleActual"])
        for _ in range(3):
            fmu.reset()
            t0 = time.process_time()
            for k in range(n):
                fmu.set_reals(ins, [0.01, 30.0])
                fmu.do_step(k * 1e-3, 1e-3)
                fmu.get_reals(outs)
            best = min(best, (time.process_time() - t0) / n)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one run of each command, fewer steps")
    args = ap.parse_args()
    print(host_load())
    compile_bytecode()
    n = 1000 if args.quick else 10_000
    with tempfile.TemporaryDirectory(prefix="canhil-fmu-bench-") as folder:
        subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(SOURCE), "-d", folder], check=True,
                       capture_output=True)
        fmu_path = Path(folder) / "SingleTrack.fmu"
        own = own_step_s(n)
        through = adapter_step_s(fmu_path, n)
        row("FMU plant step through canhil.fmu (fmpy: set, doStep, get)", f"{1e6 * through:.1f} us",
            f"the FMU's own Python do_step {1e6 * own:.1f} us; FMI and fmpy add {1e6 * (through - own):.1f} us",
            "-", "-", "measured")
        repeat = 1 if args.quick else 5
        cmd = [*CANHIL, "sim", "--scenario", "dlc", "--bus", "loaded", "--json"]
        st_wall, st_cpu, _ = best_child([*cmd, "--plant", "st"], repeat)
        wall, cpu, out = best_child([*cmd, "--plant", str(fmu_path)], repeat)
    summary = json.loads(out)
    assert summary["plant"] == str(fmu_path) and "plant_event" not in summary
    row("canhil sim --scenario dlc --bus loaded --plant SingleTrack.fmu (10 s), incl. start-up",
        f"{SIM_SECONDS / wall:.1f}x real time by wall ({wall:.3f} s), {SIM_SECONDS / cpu:.1f}x by CPU ({cpu:.3f} s)",
        f"--plant st {SIM_SECONDS / st_wall:.1f}x by wall ({st_wall:.3f} s), {SIM_SECONDS / st_cpu:.1f}x by CPU: "
        f"the FMU run costs {cpu / st_cpu:.1f}x the CPU; its ~{STEPS} steps at {1e6 * through:.0f} us are "
        f"{STEPS * through:.2f} s of it", "-", "-", "measured (the FMU's own cost is what it is)")
    print(host_load())


if __name__ == "__main__":
    main()
