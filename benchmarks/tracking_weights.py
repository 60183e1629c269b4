"""The weight search behind ``hinf-tracking``: Cz = diag(w_vy, w_r, w_int) on [vy, r_err, int(r_err)].

For each weight triple of a small grid: the corrected Theorem 2 design (min-γ gain), its real-loop margin, and —
when that margin covers the bus (worst-case loop delay + half a period) — the virtual-time runs of both lane
changes on that bus. Prints one row per triple; the packaged law takes the row with the lowest single-lane-change
RMS among the covering ones. The SDPs are poorly conditioned (feasible and infeasible weights alternate), so an
infeasible row is a result, not an error; the solver that answered is printed.

Run: python benchmarks/tracking_weights.py [--quick] [--bus loaded] [--grid w_vy,w_r,w_int ...]   (about a minute
per row; --quick: the packaged law's weights only, with the single lane change, for CI)
"""

from __future__ import annotations

import argparse
import time

from _report import host_load

from canhil.bus.presets import get_preset
from canhil.cli.synth import bus_requirement
from canhil.control.design import DEFAULT_TAU_MAX_S, TRACKING_WEIGHTS, design_controller
from canhil.control.inner import default_inner
from canhil.control.model import DesignPlant
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.errors import CanhilError
from canhil.vehicle.afi import design_model
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.params import VehicleParams

GRID = [(0.5, 150.0, 1000.0), (0.5, 150.0, 900.0), (0.5, 160.0, 1000.0), (0.5, 130.0, 900.0),
        (0.5, 170.0, 1000.0), (0.5, 160.0, 950.0), (0.5, 140.0, 900.0), (0.5, 200.0, 1000.0)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bus", default="loaded")
    ap.add_argument("--reading", default="axle", choices=("axle", "wheel"))
    ap.add_argument("--grid", nargs="*", help="weight triples w_vy,w_r,w_int (default: the built-in grid)")
    ap.add_argument("--quick", action="store_true", help="the packaged law's weights, single lane change only")
    args = ap.parse_args()
    grid = [tuple(float(x) for x in g.split(",")) for g in args.grid] if args.grid else GRID
    manoeuvres = ("slc", "dlc")
    if args.quick:
        grid, manoeuvres = [tuple(TRACKING_WEIGHTS)], ("slc",)
    print(host_load())
    params = VehicleParams(u_max_reading=args.reading)
    m = design_model(params)
    plant = DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca)
    bus = bus_requirement(args.bus)
    preset = get_preset(args.bus)
    print(f"bus {args.bus}: worst-case loop delay {1e3 * bus.worst_case_loop_delay_s:.2f} ms, "
          f"needed real-loop margin {1e3 * bus.required_s(0.01):.2f} ms")
    print("weights | K_r, K_int | gamma | solver | real margin (ms) | slc RMS / peak | dlc RMS / peak | "
          "max |Fyf dem| | s")
    for w in grid:
        start = time.perf_counter()
        try:
            cf = design_controller("hinf-tracking", plant, u_max=params.u_max, tau_max=DEFAULT_TAU_MAX_S,
                                   vehicle=params.to_dict(), inner=default_inner(params.cf),
                                   bus=bus.__class__("none", 0.0), performance=w)
        except CanhilError as exc:
            print(f"{w} | infeasible: {exc} | {time.perf_counter() - start:.0f}")
            continue
        real = cf.verification["real_loop"]["loop_delay_margin_s"]
        runs = ""
        dem = 0.0
        if real >= bus.required_s(0.01):
            for man in ("slc", "dlc"):
                if man not in manoeuvres:
                    runs += "(not run: --quick) | "
                    continue
                res = simulate(VehicleSpec(scenario=get_manoeuvre(man), preset=preset, params=params),
                               ControllerSpec(controller=cf))
                s = res.summary
                dem = max(dem, s["max_abs_fyf_demand_n"])
                runs += f"{s['rms_yaw_error_deg_s']:.3f} / {s['peak_yaw_error_deg_s']:.3f} | "
        else:
            runs = "(margin does not cover the bus) | | "
        print(f"{w} | {cf.K[1]:.0f}, {cf.K[2]:.0f} | {cf.gamma:.3f} | {cf.solver} | {1e3 * real:.2f} | {runs}"
              f"{dem:.0f} | {time.perf_counter() - start:.0f}", flush=True)


if __name__ == "__main__":
    main()
