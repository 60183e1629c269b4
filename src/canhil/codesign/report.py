"""``codesign.md``, ``codesign.json`` and the figures of one codesign answer."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from canhil.codesign.flow import Codesign
from canhil.control.law import save_controller
from canhil.ecu.timeouts import MIN_COMMAND_TIMEOUT_NS, MIN_DATA_TIMEOUT_NS, TIMEOUT_PERIODS
from canhil.errors import FileAccessError

RAD2DEG = 180.0 / math.pi
PRIORITIES_DBC = "priorities.dbc"  # the DBC with the identifiers a priorities proposal gives


def _percent(fraction: float | None) -> str:
    return "n/a (no status)" if fraction is None else f"{100 * fraction:.1f} %"


def _ms(seconds: float | None) -> str:
    return "unbounded" if seconds is None or not math.isfinite(seconds) else f"{1e3 * seconds:.2f} ms"


def write(result: Codesign, out: Path) -> list[Path]:
    """Write everything into ``out``; returns the files written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        files = [*figures(result, out)]
        doc = result.to_dict()
        doc["figures"] = [f.name for f in files]
        (out / "codesign.json").write_text(json.dumps(doc, indent=2, default=_json) + "\n", encoding="utf-8")
        (out / "codesign.md").write_text(markdown(result, files), encoding="utf-8")
        if result.controller is not None:
            save_controller(result.controller, out / "controller.json")
        for p in result.proposals:
            if p.kind == "priorities" and p.network is not None:  # to check, load or analyse (canhil bus analyze)
                p.network.write_dbc(out / PRIORITIES_DBC)
    except OSError as exc:
        raise FileAccessError(f"cannot write the codesign report into {out}: {exc.strerror or exc}") from None
    return [out / "codesign.md", out / "codesign.json", *files]


def _json(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return float(obj)


def _late(names: list[str]) -> str:
    return "yes" if not names else f"NO: {', '.join(names)} can miss {'it' if len(names) == 1 else 'theirs'}"


def markdown(r: Codesign, figures: list[Path]) -> str:
    b = r.delay.budget
    lines = [f"# Codesign: {r.law} on {r.network.describe()}", "", f"**Verdict: {r.verdict}.**", ""]
    if r.covered and not r.loop_closed:
        lines += ["The gain covers the worst case, but the loop did not close in its runs, so nothing is certified: "
                  + "; ".join(f"{run.scenario}: {'; '.join(run.faults)}" for run in r.runs if run.faults) + ".", ""]
    elif r.covered and not r.bound_held:
        lines += ["A run measured a loop delay beyond the worst case of the analysis (or none at all), so the "
                  "bound the design rests on did not hold.", ""]
    lines += ["## Chain of numbers", "", "| step | value |", "|---|---|",
             f"| bus | {b.messages} periodic messages, worst-case load {100 * b.utilization:.1f} % |",
             f"| every message meets its deadline | {_late(r.late_messages)} |",
             f"| sensor frame WCRT | {_ms(b.sensor_wcrt_s)} |",
             f"| sampling and task phase | {_ms(b.task_wait_s)} |",
             f"| command frame WCRT | {_ms(b.command_wcrt_s)} |",
             f"| bit rounding | {_ms(b.granularity_s)} |",
             f"| worst-case loop delay (what the vehicle ECU measures) | {_ms(r.delay.bound_s)} |",
             f"| hold of the command (period {_ms(b.controller_period_s)} + command WCRT) | {_ms(b.hold_s)} |",
             f"| worst-case input delay (loop delay + hold) | {_ms(r.delay.with_hold_s)} |",
             f"| controller's data timeout in the runs (older sensor data are not used) | {_ms(r.timeouts.data_s)} "
             f"({TIMEOUT_PERIODS} sensor periods, at least {_ms(MIN_DATA_TIMEOUT_NS / 1e9)}) |",
             f"| vehicle's command timeout in the runs (then the driver steers) | {_ms(r.timeouts.command_s)} "
             f"({TIMEOUT_PERIODS} command periods, at least {_ms(MIN_COMMAND_TIMEOUT_NS / 1e9)}) |",
             f"| safety factor | {r.safety:g} |",
             f"| design delay bound tau | {_ms(r.tau_s)} |"]
    cf = r.controller
    if cf is not None:
        lines += [f"| gains K (N/(m/s), N/(rad/s), N/rad) | {', '.join(f'{k:.0f}' for k in cf.K)} |",
                  f"| gamma | {cf.gamma:.3f} |" if cf.gamma is not None else "| gamma | (LQR: none) |"]
    if r.check is not None:
        c = r.check
        lines += [f"| controller period the loop runs at | {_ms(c.period_s)} |",
                  f"| **real-loop margin** (loop that runs, min over lambda, worst lambda {c.worst_lambda:+.1f}) | "
                  f"{_ms(c.real_margin_s)} against worst-case loop delay + half a period {_ms(c.real_required_s)}: "
                  f"{'covers' if c.ok else 'does NOT cover'} it (this decides) |",
                  f"| real-loop crossover at the margin | {c.crossover_hz:.2f} Hz |" if c.crossover_hz else None,
                  f"| AFI delay margin (Fyf as input, loop delay + hold as a pure delay) | {_ms(c.afi_margin_s)} "
                  f"against {_ms(c.afi_required_s)}: {'would cover' if c.afi_ok else 'would NOT cover'} it "
                  "(for comparison) |"]
    lines.append(f"| decided by | {r.decided_by} |")
    if r.design_error:
        lines.append(f"| not certified | {r.design_error} |")
    lines = [x for x in lines if x is not None]
    if r.runs:
        on = "" if r.plant.is_default else f", on the plant {r.plant.text} (the design never saw it)"
        lines += ["", f"## Virtual-time runs on this bus{on}", "",
                  "| manoeuvre | RMS yaw-rate error | peak error | max abs Fyf | saturated | Fyf HF RMS | "
                  "max loop delay | within bound | loop closed |", "|---|---|---|---|---|---|---|---|---|"]
        for run in r.runs:
            m = run.metrics
            hf = "n/a" if m["fyf_hf_rms_n"] is None else f"{m['fyf_hf_rms_n']:.1f} N"
            measured = f"{_ms(m['loop_delay_max_s'])} over {m['loop_delay_count']} commands" \
                if m["loop_delay_count"] else "none measured"
            closed = "NO: " + "; ".join(run.faults) if run.faults else \
                f"yes ({m['commands_applied']} commands applied, ends {m['controller_status']})"
            lines.append(f"| {run.scenario} | {m['rms_yaw_error_deg_s']:.3f} deg/s | "
                         f"{m['peak_yaw_error_deg_s']:.3f} deg/s | {m['max_abs_fyf_n']:.0f} N of "
                         f"{m['u_max_n']:.0f} N | {_percent(m['saturated_fraction'])} | {hf} | "
                         f"{measured} | "
                         f"{'yes' if run.within(r.delay.bound_s) else 'NO'} | {closed} |")
    if not r.covered:
        lines += ["", "## Network changes that certify it", ""]
        if r.hopeless is not None:
            lines.append(f"No network change helps: {r.hopeless}.")
        else:
            if r.tau_limit_s is not None:
                lines += [f"The largest tau the {r.law} synthesis solves is {_ms(r.tau_limit_s)}; changes whose "
                          f"{r.safety:g} x (loop delay + hold) exceeds it are skipped.", ""]
            lines += ["Each change is re-analysed, designed for and judged as the bus was: the real-loop margin "
                      "of its gain must cover its worst-case loop delay + half a period.", "",
                      "| change | loop delay | loop delay + hold | tau | real-loop margin / needed | AFI margin | "
                      "certified |", "|---|---|---|---|---|---|---|"]
            for p in r.proposals:
                if p.network is None:
                    skipped = "".join(f"; {change} not judged: {why}" for change, why in p.skipped.items())
                    lines.append(f"| {p.kind}: {p.change} ({p.tried} judged{skipped}) | | | | | | no |")
                    continue
                c = p.check
                change = f"{p.change} (in {PRIORITIES_DBC})" if p.kind == "priorities" else p.change
                lines.append(f"| {change} | {_ms(p.delay.bound_s)} | {_ms(p.delay.with_hold_s)} | "
                             f"{_ms(p.judgement.tau_s)} | {_ms(c.real_margin_s)} / {_ms(c.real_required_s)} | "
                             f"{_ms(c.afi_margin_s)} | {'yes' if p.feasible else 'no'} |")
    if figures:
        lines += ["", "## Figures", ""] + [f"![{f.stem}](figures/{f.name})" for f in figures]
    return "\n".join(lines) + "\n"


def figures(r: Codesign, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    files = []
    b = r.delay.budget
    if r.delay.bounded:
        fig, ax = plt.subplots(figsize=(7, 3.2))
        parts = [("sensor WCRT", b.sensor_wcrt_s), ("sampling", b.task_wait_s), ("command WCRT", b.command_wcrt_s),
                 ("hold", b.hold_s)]
        left = 0.0
        for (label, value), colour in zip(parts, ("tab:blue", "tab:orange", "tab:green", "tab:gray")):
            ax.barh(0, 1e3 * value, left=1e3 * left, color=colour, label=label)
            left += value
        ax.axvline(1e3 * r.tau_s, color="k", ls="--", label=f"design tau ({r.safety:g} x)")
        measured = [run.metrics["loop_delay_max_s"] for run in r.runs]
        if measured:
            ax.axvline(1e3 * max(measured), color="tab:red", label="max measured loop delay")
        if r.check is not None:
            ax.axvline(1e3 * r.check.real_required_s, color="tab:olive", ls="-.", label="loop delay + T/2 (needed)")
            if math.isfinite(r.check.real_margin_s):
                ax.axvline(1e3 * r.check.real_margin_s, color="tab:purple", ls=":", label="real-loop margin")
        ax.set_yticks([])
        ax.set_xlabel("ms")
        ax.set_title("worst-case loop delay, design bound and margin")
        ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        files.append(folder / "delay_chain.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    for run in r.runs:
        s = run.series
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        a1.plot(s["t"], RAD2DEG * s["r_ref"], "k--", label="reference r_d")
        a1.plot(s["t"], RAD2DEG * s["r"], label="yaw rate r")
        a1.set_ylabel("deg/s")
        a1.legend(fontsize=8)
        a2.plot(s["t"], s["fyf"], label="Fyf")
        for sign in (1, -1):
            a2.axhline(sign * run.metrics["u_max_n"], color="tab:red", ls=":")
        a2.set_ylabel("N")
        a2.set_xlabel("s")
        a1.set_title(f"{run.scenario}: {r.law} designed for tau = {_ms(r.tau_s)}")
        fig.tight_layout()
        files.append(folder / f"{run.scenario}.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files
