"""The paper's Figures 2–15 (one signal per figure, every controller × network in the legend), the loop-delay
histograms and the lateral-acceleration comparison of the two readings of u1max. PNG, via matplotlib's
object API (no pyplot state, no display needed)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from canhil.paper.claims import AY_PAPER_M_S2, DELAYED, ay_bound
from canhil.paper.experiment import LAW_INFO, ControllerSet, RunKey, RunResult
from canhil.paper.floor import Floor
from canhil.vehicle.plants import PlantSpec

DEG = 180.0 / math.pi
PAPER_FIRST_FIGURE = {"slc": 2, "dlc": 9}  # Figures 2–8: single lane change, 9–15: double lane change
NETWORK_STYLE = {"ideal": "-", "loaded": "--"}
OTHER_STYLES = (":", "-.")
SIZE_IN = (8.0, 5.5)
DPI = 110


@dataclass(frozen=True)
class Panel:
    key: str  # series name
    stem: str
    title: str
    ylabel: str
    scale: float = 1.0


PANELS: tuple[Panel, ...] = (
    Panel("steer_request", "steer_request", "driver's front-wheel steering request", "δ_sw (deg)", DEG),
    Panel("steer_cmd", "front_steer_angle", "front-wheel steering angle (controller command)", "δf (deg)", DEG),
    Panel("fyf", "front_lateral_force", "actual front-tyre lateral force", "Fyf (N)"),
    Panel("vx", "vx", "longitudinal velocity", "vx (m/s)"),
    Panel("vy", "vy", "lateral velocity", "vy (m/s)"),
    Panel("r", "yaw_rate", "yaw rate", "r (deg/s)", DEG),
    Panel("ay", "lateral_acceleration", "lateral acceleration", "ay (m/s²)"),
)


def _style(network: str, networks: list[str]) -> str:
    if network in NETWORK_STYLE:
        return NETWORK_STYLE[network]
    others = [n for n in networks if n not in NETWORK_STYLE]
    return OTHER_STYLES[others.index(network) % len(OTHER_STYLES)]


def _label(key: RunKey) -> str:
    info = LAW_INFO.get(key.law)
    return f"{info.label if info else key.law}, {key.network}"


def _new_figure(nrows: int = 1, ncols: int = 1, size: tuple[float, float] = SIZE_IN) -> tuple[Any, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def _hline_pair(ax: Any, value: float, label: str, style: str, color: str = "black") -> None:
    ax.axhline(value, color=color, linestyle=style, linewidth=0.9, label=label)
    ax.axhline(-value, color=color, linestyle=style, linewidth=0.9)


def paper_figures(results: list[RunResult], manoeuvre: str, title: str, cset: ControllerSet,
                  folder: Path, floor: Floor | None = None, plant: str = "st") -> list[Path]:
    """Figures 2–8 (slc) or 9–15 (dlc) for one reading on one plant; other manoeuvres get the same set,
    unnumbered. The yaw-rate figure also draws the tracking floor's trajectory (``floor``:
    :class:`canhil.paper.floor.Floor`)."""
    runs = [r for r in results if r.key.manoeuvre == manoeuvre and r.key.reading == cset.reading
            and r.key.plant == plant]
    if not runs:
        return []
    networks = list(dict.fromkeys(r.key.network for r in runs))
    first = PAPER_FIRST_FIGURE.get(manoeuvre)
    paths = []
    for i, panel in enumerate(PANELS):
        fig, axes = _new_figure()
        ax = axes[0][0]
        if panel.key == "steer_request":
            ax.plot(runs[0].series["t"], runs[0].series["steer_request"] * DEG, color="black",
                    label="driver's request δ_sw")
        else:
            if panel.key == "r":
                ax.plot(runs[0].series["t"], runs[0].series["r_ref"] * DEG, color="black", linewidth=1.6,
                        label="reference r_d")
                if floor is not None:
                    ax.plot(floor.t, floor.r_deg_s, color="grey", linewidth=2.4, alpha=0.6,
                            label=f"tracking floor (|Fyf| ≤ u_max, full preview): RMS error "
                                  f"{floor.rms_deg_s:.3f} deg/s")
            for r in runs:
                info = LAW_INFO.get(r.key.law)
                ax.plot(r.series["t"], r.series[panel.key] * panel.scale, linewidth=1.0,
                        color=info.color if info else None, linestyle=_style(r.key.network, networks),
                        label=_label(r.key))
        _extras(ax, panel, cset, runs)
        number = f"Figure {first + i}: " if first is not None else ""
        on = "" if plant == "st" else f", plant {plant}"
        ax.set_title(f"{number}{panel.title}\n{title}{on}, u1max read per {cset.reading} "
                     f"(|Fyf| ≤ {cset.params.u_max:.0f} N)", fontsize="medium")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(panel.ylabel)
        ax.grid(True, alpha=0.3)
        fig.legend(loc="outside lower center", ncols=2, fontsize="small")
        prefix = f"fig{first + i:02d}_" if first is not None else ""
        path = folder / f"{prefix}{manoeuvre}_{panel.stem}.png"
        fig.savefig(path)
        paths.append(path)
    return paths


def _extras(ax: Any, panel: Panel, cset: ControllerSet, runs: list[RunResult]) -> None:
    p = cset.params
    if panel.key == "fyf":
        _hline_pair(ax, p.u_max, f"±u_max = {p.u_max:.0f} N (controller limit)", "-.")
        _hline_pair(ax, p.mu * p.fzf, f"±μ·Fzf = {p.mu * p.fzf:.0f} N (tyre friction limit)", ":", "grey")
    elif panel.key == "ay":
        _hline_pair(ax, ay_bound(p), f"±u_max·l/(lr·m) = {ay_bound(p):.2f} m/s² (steady bound)", "-.")
        ax.axhline(AY_PAPER_M_S2, color="grey", linestyle=":", linewidth=0.9,
                   label=f"paper: ay = {AY_PAPER_M_S2} m/s²")
    elif panel.key == "vx":
        lo, hi = ax.get_ylim()
        mid = 0.5 * (lo + hi)
        ax.set_ylim(min(lo, mid - 0.5), max(hi, mid + 0.5))  # a constant speed is not drawn as noise


def delay_histograms(results: list[RunResult], budgets: dict[str, Any], tau_max: float, path: Path) -> Path:
    """One panel per network: the loop delays of all its runs (from the traces), the analytical worst case
    and the design's τ̄."""
    networks = list(dict.fromkeys(r.key.network for r in results))
    fig, axes = _new_figure(len(networks), 1, (8.0, 2.6 * len(networks) + 0.6))
    top = max([tau_max] + [b.total_s for b in budgets.values() if b.bounded]
              + [float(r.delays_s.max()) for r in results if r.delays_s.size]) * 1e3 * 1.05
    bins = np.arange(0.0, top + 0.1, 0.1)
    for ax, net in zip(axes[:, 0], networks):
        delays = np.concatenate([r.delays_s for r in results if r.key.network == net] or [np.zeros(0)]) * 1e3
        ax.hist(delays, bins=bins, histtype="stepfilled", color="tab:blue", alpha=0.8,
                label=f"measured ({delays.size} commands)")
        budget = budgets.get(net)
        if budget is not None and budget.bounded:
            ax.axvline(budget.total_s * 1e3, color="tab:red", linestyle="--",
                       label=f"analytical worst case {budget.total_s * 1e3:.2f} ms")
        ax.axvline(tau_max * 1e3, color="black", linestyle=":", label=f"τ̄ = {tau_max * 1e3:.0f} ms (design)")
        if delays.size:
            ax.axvline(delays.max(), color="tab:orange", linestyle="-", linewidth=1.0,
                       label=f"observed max {delays.max():.2f} ms")
        ax.set_title(f"loop delay, sampling to command in effect: network {net}")
        ax.set_xlabel("loop delay (ms)")
        ax.set_ylabel("commands per 0.1 ms")
        ax.set_xlim(0.0, top)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", loc="upper right")
    fig.savefig(path)
    return path


def ay_readings(results: list[RunResult], sets: dict[str, ControllerSet], manoeuvres: tuple[str, ...],
                titles: dict[str, str], path: Path) -> Path | None:
    """Lateral acceleration of Controllers 1 and 2 on the delayed network under both readings of u1max."""
    if len(sets) < 2:
        return None
    fig, axes = _new_figure(len(manoeuvres), 1, (8.0, 3.0 * len(manoeuvres) + 1.4))
    styles = {"axle": "-", "wheel": "--"}
    for ax, man in zip(axes[:, 0], manoeuvres):
        for r in results:
            k = r.key
            if k.manoeuvre == man and k.network == DELAYED and k.law in ("hinf", "lqr-paper") and k.plant == "st":
                ax.plot(r.series["t"], r.series["ay"], color=LAW_INFO[k.law].color,
                        linestyle=styles.get(k.reading, ":"), linewidth=1.0,
                        label=f"{LAW_INFO[k.law].label}, {k.network}, {k.reading} reading")
        for reading, cset in sets.items():
            _hline_pair(ax, ay_bound(cset.params), f"±steady bound, {reading} reading "
                        f"({ay_bound(cset.params):.2f} m/s²)", styles.get(reading, ":"))
        ax.axhline(AY_PAPER_M_S2, color="grey", linestyle=":", label=f"paper: ay = {AY_PAPER_M_S2} m/s²")
        ax.set_title(f"lateral acceleration under both readings of u1max: {titles.get(man, man)}",
                     fontsize="medium")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("ay (m/s²)")
        ax.grid(True, alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize="small")
    fig.savefig(path)
    return path


def body_figure(results: list[RunResult], manoeuvre: str, title: str, plant: PlantSpec, network: str,
                path: Path) -> Path | None:
    """Roll angle and lateral load transfer (left minus right tyre loads, per axle) of ``plant``'s runs."""
    runs = [r for r in results if r.key.manoeuvre == manoeuvre and r.key.plant == plant.text
            and r.key.network == network and "roll" in r.series]
    if not runs:
        return None
    fig, axes = _new_figure(3, 1, (8.0, 9.0))
    for r in runs:
        info = LAW_INFO.get(r.key.law)
        style = {"color": info.color if info else None, "linewidth": 1.0,
                 "linestyle": "-" if r.key.reading == "axle" else "--"}
        label = f"{info.label if info else r.key.law}, {r.key.reading} reading"
        s = r.series
        axes[0][0].plot(s["t"], s["roll"] * DEG, label=label, **style)
        axes[1][0].plot(s["t"], s["fz_lf"] - s["fz_rf"], **style)
        axes[2][0].plot(s["t"], s["fz_lr"] - s["fz_rr"], **style)
    for ax, ylabel, what in ((axes[0][0], "roll (deg)", "body roll"),
                             (axes[1][0], "Fz left − right (N)", "front axle lateral load transfer"),
                             (axes[2][0], "Fz left − right (N)", "rear axle lateral load transfer")):
        ax.set_ylabel(ylabel)
        ax.set_title(f"{what}: {title}, plant {plant.text}, network {network}", fontsize="medium")
        ax.grid(True, alpha=0.3)
    axes[2][0].set_xlabel("time (s)")
    fig.legend(loc="outside lower center", ncols=2, fontsize="small")
    fig.savefig(path)
    return path
