"""Trade-off figures of a study: tracking against bit rate and bus load, the certified region against the
measured stability, and the Pareto front of tracking error against bit rate."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any


def _ok(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if not r["error"] and math.isfinite(r["rms_yaw_error_deg_s"])]


def pareto(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The points no other point beats in both coordinates (both minimised), by increasing x."""
    front: list[tuple[float, float]] = []
    for x, y in sorted(points):
        if not front or y < front[-1][1]:
            front.append((x, y))
    return front


def _label(ax: Any, x: str, y: str, title: str) -> None:
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)


def _save(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figures(rows: list[dict[str, Any]], folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = _ok(rows)
    if not ok:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    stable = [r["loop_closed"] and not r["oscillating"] and r["within_fyf_limit"] for r in ok]
    colours = ["tab:green" if s else "tab:red" for s in stable]
    rms = [r["rms_yaw_error_deg_s"] for r in ok]

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    a1.scatter([r["bitrate"] / 1000 for r in ok], rms, c=colours, s=14)
    a1.set_xscale("log")
    a1.set_xlabel("bit rate (kbit/s)")
    a1.set_ylabel("RMS yaw-rate error (deg/s)")
    a2.scatter([100 * r["bus_load_mean"] for r in ok], rms, c=colours, s=14)
    a2.set_xlabel("measured mean bus load (%)")
    fig.suptitle("tracking against the network (green: loop closed, within |Fyf| limits, not oscillating)",
                 fontsize=9)
    files.append(_save(plt, fig, folder / "tracking_vs_network.png"))

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ringing = ["tab:red" if r["oscillating"] else "tab:green" for r in ok]  # stability alone, not the force limit
    finite = [(r, c) for r, c in zip(ok, ringing)
              if math.isfinite(r["real_loop_required_s"]) and math.isfinite(r["real_loop_margin_s"])]
    xs = [1e3 * r["real_loop_required_s"] for r, _ in finite]
    ax.scatter(xs, [1e3 * r["real_loop_margin_s"] for r, _ in finite], c=[c for _, c in finite], s=14)
    if xs:
        top = max(xs + [1e3 * r["real_loop_margin_s"] for r, _ in finite])
        ax.plot([0, top], [0, top], "k--", lw=1, label="margin = worst-case loop delay + T/2")
        ax.fill_between([0, top], [0, top], [top, top], color="tab:blue", alpha=0.08, label="certified")
    _label(ax, "worst-case loop delay + half a period (ms)", "real-loop margin (ms)",
           "certified region against measured stability (red: oscillated)")
    files.append(_save(plt, fig, folder / "certified_vs_measured.png"))

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    pts = [(r["bitrate"] / 1000, r["rms_yaw_error_deg_s"]) for r in ok]
    ax.scatter(*zip(*pts), s=10, color="0.6", label="runs")
    front = pareto(pts)
    ax.plot(*zip(*front), "o-", color="tab:blue", label="Pareto front")
    ax.set_xscale("log")
    _label(ax, "bit rate (kbit/s)", "RMS yaw-rate error (deg/s)", "Pareto front: tracking error against bit rate")
    files.append(_save(plt, fig, folder / "pareto.png"))
    return files
