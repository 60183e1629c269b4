"""Synthesis speed: one SDP, a full H∞ design (κ search, both steps) and the LQR baselines.

Goal: a full design in under 10 s on a 2-core machine. Run: python benchmarks/synthesis.py [--quick] [--sweep]
(--quick: one run of each, for CI; --sweep also prints γ_min against τ̄, which takes about a minute).
"""

from __future__ import annotations

import argparse
import statistics
import time

from _report import host_load

from canhil.control.design import DEFAULT_TAU_MAX_S
from canhil.control.lqr import LQR_R, design_lqr
from canhil.control.model import DesignPlant
from canhil.control.synthesis import _Sdp, design_hinf
from canhil.vehicle.afi import design_model
from canhil.vehicle.params import VehicleParams

GOAL_S = 10.0


def _timed(fn, repeat: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="one run of each design (CI): not a median")
    parser.add_argument("--sweep", action="store_true", help="also tabulate gamma_min against tau_max")
    args = parser.parse_args()
    resolves, designs, lqrs = (1, 1, 3) if args.quick else (5, 3, 20)
    tau_max = DEFAULT_TAU_MAX_S  # the packaged laws' delay bound (the controller file holds τ̄, not the vehicle)
    print(host_load())
    params = VehicleParams()
    m = design_model(params)
    plant = DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca)
    scaled = plant.scaled(params.u_max)

    start = time.perf_counter()
    import cvxpy  # noqa: F401  (timed apart: the first design in a process pays for it)

    print(f"import cvxpy: {time.perf_counter() - start:.3f} s")
    start = time.perf_counter()
    sdp = _Sdp(scaled, tau_max, 1.0)
    build = time.perf_counter() - start
    first, _ = _timed(lambda: sdp.solve(0.008), 1)
    solve, res = _timed(lambda: sdp.solve(0.009), resolves)
    print(f"one SDP (state feedback, kappa fixed): build {build:.3f} s, first solve {first:.3f} s "
          f"(compiles), re-solve {solve:.3f} s median of {resolves}, gamma {res.gamma:.4f}, solver {res.solver}")

    full, d = _timed(lambda: design_hinf(plant, tau_max=tau_max, u_max=params.u_max), designs)
    print(f"full hinf design (tau_max {tau_max} s): {full:.2f} s median of {designs}, {d.sdp_count} SDPs, "
          f"{full / d.sdp_count * 1e3:.0f} ms per SDP; {full / GOAL_S:.2f} of the {GOAL_S:.0f} s goal")
    print(f"  gamma_sf {d.gamma_state_feedback:.4f}  gamma_min {d.gamma_min:.4f}  gamma {d.gamma:.4f}  "
          f"kappa {d.kappa:.5f}  K {[round(float(k), 1) for k in d.K.ravel()]}")

    lqr, _ = _timed(lambda: design_lqr(plant.A0, plant.B, u_max=params.u_max, R=LQR_R["lqr"]), lqrs)
    print(f"lqr design: {lqr * 1e3:.2f} ms median of {lqrs}")

    if args.sweep:
        print("tau_max_s  gamma_state_feedback  gamma_min  seconds")
        for tau in (0.001, 0.01, 0.02, 0.05, 0.08, 0.1):
            r = design_hinf(plant, tau_max=tau, u_max=params.u_max)
            print(f"{tau:<9g}  {r.gamma_state_feedback:<20.4f}  {r.gamma_min:<9.4f}  {r.seconds:.2f}")


if __name__ == "__main__":
    main()
