"""Plots of a log: chosen signals against time, and the review's figure (matplotlib, Agg backend, to a file)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from canhil.bus.candump import LogFrame
from canhil.codec.messages import MessageCodec, build_codecs
from canhil.errors import FileAccessError, InputError

if TYPE_CHECKING:
    from cantools.database import Database


@dataclass
class Series:
    """The samples of one signal of a log, to plot against time."""

    codec: MessageCodec
    signal: str
    t: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"{self.codec.name}.{self.signal}"

    @property
    def unit(self) -> str:
        return self.codec.by_name[self.signal].unit


def resolve_signals(db: Database, names: Sequence[str]) -> list[Series]:
    """``Msg.Signal`` or a ``Signal`` name that only one message has; InputError names what is wrong."""
    codecs = list(build_codecs(db).values())
    out = []
    for name in names:
        if "." in name:
            msg, sig = name.split(".", 1)
            matches = [c for c in codecs if c.name == msg]
            if not matches:
                raise InputError(f"signal {name!r}: no message {msg!r} in the DBC")
            if sig not in matches[0].by_name:
                raise InputError(f"signal {name!r}: message {msg} has no signal {sig!r}")
            out.append(Series(matches[0], sig))
            continue
        matches = [c for c in codecs if name in c.by_name]
        if not matches:
            raise InputError(f"signal {name!r} is in no message of the DBC")
        if len(matches) > 1:
            raise InputError(f"signal {name!r} is in several messages ({', '.join(c.name for c in matches)}): "
                             f"write Msg.{name}")
        out.append(Series(matches[0], name))
    return out


def collect(series: list[Series], frames: Iterable[LogFrame]) -> float | None:
    """Fill the series from the frames that decode (bad length or CRC skipped); returns the first timestamp."""
    wanted: dict[tuple[int, bool], list[Series]] = {}
    for s in series:
        wanted.setdefault((s.codec.frame_id, s.codec.extended), []).append(s)
    t0 = None
    for frame in frames:
        if t0 is None:
            t0 = frame.timestamp
        group = wanted.get((frame.can_id, frame.extended))
        if group is None or frame.error or frame.remote or group[0].codec.verify(frame.data) is not None:
            continue
        values = group[0].codec.decode(frame.data, check=False)
        for s in group:
            s.t.append(frame.timestamp)
            s.y.append(values[s.signal])
    return t0


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | os.PathLike[str]) -> None:
    """Write exactly ``path``: in the format its suffix names, PNG without one (matplotlib would append
    ``.png`` to the name and write another file than the one reported)."""
    suffix = os.path.splitext(os.fspath(path))[1].lstrip(".").lower()
    try:
        fig.savefig(path, dpi=110, format=suffix or "png")
    except (OSError, ValueError) as exc:
        raise FileAccessError(f"cannot write plot {path}: {exc}") from None


def plot_series(series: list[Series], t0: float | None, path: str | os.PathLike[str], title: str) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(len(series), 1, sharex=True, squeeze=False, figsize=(9, 1.2 + 2.0 * len(series)))
    t0 = t0 or 0.0
    for ax, s in zip(axes[:, 0], series):
        if s.t:
            ax.plot([t - t0 for t in s.t], s.y, drawstyle="steps-post", linewidth=1)
        else:
            ax.text(0.5, 0.5, "no frames", ha="center", va="center", transform=ax.transAxes)
        ax.set_ylabel(f"{s.label}\n[{s.unit}]" if s.unit else s.label)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel(f"time since first frame [s] (t0 = {t0:.6f})")
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_review(result: dict[str, Any], path: str | os.PathLike[str], title: str) -> None:
    """Loop-delay histogram and bus load per window (the parts of the review that have data)."""
    plt = _pyplot()
    hist = (result.get("loop_delay_s") or {}).get("histogram")
    load = result.get("bus_load") or {}
    panels = [p for p, ok in (("delay", hist), ("load", load.get("windows"))) if ok]
    if not panels:
        raise InputError("nothing to plot: no loop delays and no bus load (give --bitrate)")
    fig, axes = plt.subplots(len(panels), 1, squeeze=False, figsize=(9, 1.5 + 2.5 * len(panels)))
    for ax, panel in zip(axes[:, 0], panels):
        if panel == "delay":
            edges = [e * 1000 for e in hist["edges"]]
            ax.stairs(hist["counts"], edges, fill=True)
            tau = (result.get("verdict") or {}).get("tau_max_s")
            if tau is not None:
                ax.axvline(tau * 1000, color="red", linestyle="--", label=f"tau_max {tau * 1000:g} ms")
                ax.legend()
            ax.set_xlabel("loop delay: sample to command end of frame [ms]")
            ax.set_ylabel("commands")
        else:
            start = load["windows"][0]["start_s"]
            ax.step([w["start_s"] - start for w in load["windows"]], [w["load"] for w in load["windows"]],
                    where="post")
            ax.set_xlabel(f"time since first window [s] ({load['window_s']:g} s windows)")
            ax.set_ylabel(f"bus load at {load['bitrate']} bit/s")
            ax.set_ylim(bottom=0)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
