"""``metrics.json`` and ``results.md``: every number comes from this invocation's runs."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from canhil.control.measures import HIGH_PASS_HZ, HIGH_PASS_ORDER, OSCILLATION_FRACTION, SETTLE_S, oscillates
from canhil.paper import claims as cl
from canhil.paper.experiment import LAW_INFO, ControllerSet, PaperConfig, RunResult
from canhil.paper.plants import FLOOR_DEFINITION
from canhil.trace.loop_delay import delay_figures

FORMAT = "canhil-paper/1"
FLOOR_ZERO_DEG_S = 0.01  # a floor below this is "the reference can be tracked": a ratio to it means nothing


def pooled_delays(results: list[RunResult], network: str) -> dict[str, Any]:
    """Loop delays of every run on ``network``: exact min/max from the ECU, median/p99 of the traces' delays
    pooled, by the one definition the ECU and the trace review use (:func:`~canhil.trace.loop_delay.delay_figures`)."""
    runs = [r for r in results if r.key.network == network]
    ecu = [r.summary.get("loop_delay_s", {}) for r in runs]
    ecu = [d for d in ecu if d.get("count")]
    pooled = delay_figures(x for r in runs for x in r.delays_s.tolist())
    if not ecu or not pooled["count"]:
        return {"count": 0, "min_s": None, "median_s": None, "p99_s": None, "max_s": None}
    return {
        "count": int(sum(d["count"] for d in ecu)),
        "min_s": min(d["min_s"] for d in ecu),
        "median_s": pooled["median_s"],
        "p99_s": pooled["p99_s"],
        "max_s": max(d["max_s"] for d in ecu),
    }


def controller_rows(sets: dict[str, ControllerSet]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for reading, cset in sets.items():
        rows: dict[str, Any] = {}
        for law, cf in cset.files.items():
            margin = cf.delay_margin_s
            real = cf.verification.get("real_loop", {})
            rows[law] = {"label": LAW_INFO[law].label if law in LAW_INFO else law, "source": cset.source[law],
                         "u_max_n": cf.u_max, "tau_max_s": cf.tau_max,
                         "delay_margin_s": None if math.isinf(margin) else margin,
                         "crossover_rad_s": _worst_afi_crossover(cf.verification),
                         "real_loop_margin_s": real.get("loop_delay_margin_s"),
                         "real_loop_crossover_hz": real.get("crossover_hz"),
                         "real_loop_required_s": real.get("required_s"), "real_loop_bus": real.get("bus"),
                         "gamma": cf.gamma, "solver": cf.solver,
                         "verification_ok": bool(cf.verification.get("ok")), "K": list(cf.K)}
        out[reading] = {"controllers": rows, "missing": dict(cset.missing)}
    return out


def _worst_afi_crossover(ver: dict[str, Any]) -> float | None:
    rows = [r for r in ver.get("per_lambda", []) if r.get("delay_margin_s") is not None]
    return min(rows, key=lambda r: r["delay_margin_s"])["crossover_rad_s"] if rows else None


def metrics_document(cfg: PaperConfig, laws: tuple[str, ...], sets: dict[str, ControllerSet],
                     presets: dict[str, Any], budgets: dict[str, Any], results: list[RunResult],
                     claims: list[cl.Claim], wall_s: float, floors: dict[tuple[str, ...], Any],
                     margins: dict[str, Any] | None = None) -> dict[str, Any]:
    """``floors`` by (reading, manoeuvre) for the single-track plant and (plant, reading, manoeuvre) for the
    others; ``margins`` by plant (:func:`canhil.paper.plants.plant_margins`) for the others."""
    root = cfg.out
    doc = {
        "format": FORMAT,
        "quick": cfg.quick,
        "config": {"manoeuvres": list(cfg.manoeuvres), "laws": list(laws), "networks": list(cfg.networks),
                   "readings": list(sets), "controller_offset_s": cfg.controller_offset_s, "jobs": cfg.jobs,
                   "plants": [p.text for p in cfg.plants]},
        "definitions": {
            "fyf_hf_rms_n": f"RMS of Fyf high-pass filtered above {HIGH_PASS_HZ} Hz (order-{HIGH_PASS_ORDER} "
                            f"Butterworth, zero phase) from {SETTLE_S} s after the steering request is back at "
                            "0 to the end of the run",
            "time_at_saturation_s": "time the applied force demand sat at +-u_max",
            "loop_delay_s": "sampling instant of VDM_Sensors to the end of the LCC_Command frame echoing it",
            "oscillation_fraction": OSCILLATION_FRACTION, "ay_paper_m_s2": cl.AY_PAPER_M_S2,
            "ay_tolerance": cl.AY_TOLERANCE, "tracking_fraction": cl.TRACKING_FRACTION,
            "floor_ratio_target": cl.FLOOR_RATIO_TARGET,
        },
        "floors": {reading: {key[1]: f.to_dict() for key, f in floors.items() if key[0] == reading and len(key) == 2}
                   for reading in sets},
        "controllers": controller_rows(sets),
        "networks": {net: {"preset": presets[net].to_dict(), "budget": budgets[net].to_dict(),
                           "observed": pooled_delays(results, net)} for net in cfg.networks},
        "runs": [{"id": r.key.id, "manoeuvre": r.key.manoeuvre, "law": r.key.law, "network": r.key.network,
                  "reading": r.key.reading, "plant": r.key.plant, "trace": str(r.trace.relative_to(root)),
                  "seconds": r.seconds, "metrics": r.measures} for r in results],
        "claims": [c.to_dict() for c in claims],
        "controller_period_s": next(iter(budgets.values())).controller_period_s,
        "wall_time_s": wall_s,
    }
    others = [p for p in cfg.plants if not p.is_default]
    if others:
        doc["plants"] = {p.text: {
            "floor_definition": FLOOR_DEFINITION,
            "floors": {reading: {key[2]: f.to_dict() for key, f in floors.items() if key[:2] == (p.text, reading)}
                       for reading in sets},
            "real_loop": (margins or {}).get(p.text, {}),
        } for p in others}
    return doc


def write_json(doc: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")


# -- results.md ---------------------------------------------------------------------------------------------
def _cell(value: Any) -> str:
    return str(value).replace("|", "\\|")


def md_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _ms(value: float | None) -> str:
    return "—" if value is None else f"{1e3 * value:.2f}"


def _num(value: float | None, fmt: str = ".2f") -> str:
    return "—" if value is None else format(value, fmt)


def _delays(d: dict[str, Any]) -> str:
    return " / ".join(_ms(d.get(k)) for k in ("min_s", "median_s", "p99_s", "max_s"))


def results_markdown(doc: dict[str, Any], titles: dict[str, str], figures: list[Path], root: Path) -> str:
    out = ["# The paper's experiment over the emulated CAN bus", ""]
    out += [_intro(doc), "", _summary_md(doc), ""]
    out += ["## Controllers", "", _controllers_md(doc), ""]
    out += ["## Networks: loop delay, analysed and measured", "", _networks_md(doc), ""]
    story = _controller2_md(doc)
    if story:
        out += [story, ""]
    for reading in doc["config"]["readings"]:
        for man in doc["config"]["manoeuvres"]:
            out += [_manoeuvre_md(doc, man, reading, titles.get(man, man)), ""]
    out += ["## Claims", "", _claims_md(doc), ""]
    for plant in doc.get("plants", {}):
        out += [_plant_md(doc, plant, titles), ""]
    out += ["## Definitions", "", _definitions_md(doc), ""]
    out += ["## Files", ""]
    out += [f"- `{p.relative_to(root)}`" for p in figures]
    out += ["- `metrics.json`: every number above, per run", "- `traces/`: the candump -L log of every run", ""]
    return "\n".join(out)


def _intro(doc: dict[str, Any]) -> str:
    cfg = doc["config"]
    kind = "the quick version (`--quick`)" if doc["quick"] else "the full set"
    readings = {"axle": "the *axle* reading takes u1max = 1125 N as the limit on the front axle force Fyf "
                        "(the packaged controllers)",
                "wheel": "the *wheel* reading takes it per wheel, |Fyf| ≤ 2250 N, with every controller "
                         "designed for it in this run"}
    read = "; ".join(readings[r] for r in cfg["readings"])
    return (f"This is {kind}: {len(doc['runs'])} runs, manoeuvres {', '.join(cfg['manoeuvres'])} × controllers "
            f"{', '.join(cfg['laws'])} × networks {', '.join(cfg['networks'])} × readings of u1max "
            f"{', '.join(cfg['readings'])}. Every run is both ECUs in virtual time, exchanging DBC-encoded, "
            "E2E-protected frames over python-can's virtual interface, with the vehicle ECU emulating the bus "
            f"timing (arbitration, frame lengths, the restbus where the preset plays one). Of the readings, {read}. "
            "Nothing below is stored: it was all computed by this invocation.")


def _summary_md(doc: dict[str, Any]) -> str:
    """One line per reading: how many of the paper's claims reproduce, and the tracking design's targets."""
    lines = []
    for reading in doc["config"]["readings"]:
        mine = [c for c in doc["claims"] if c["reading"] == reading and c.get("plant", "st") == "st"]
        paper = [c for c in mine if c["verdict"] in (cl.REPRODUCED, cl.NOT_REPRODUCED)]
        targets = [c for c in mine if c["verdict"] in (cl.TARGET_MET, cl.TARGET_MISSED)]
        yes = [c["id"] for c in paper if c["verdict"] == cl.REPRODUCED]
        no = [c["id"] for c in paper if c["verdict"] == cl.NOT_REPRODUCED]
        line = f"- **{reading} reading**: {len(yes)} of {len(paper)} claims checked here reproduce"
        line += f" ({', '.join(yes)})" if yes else ""
        line += f"; not reproduced: {', '.join(no)}" if no else ""
        if targets:
            met = sum(c["verdict"] == cl.TARGET_MET for c in targets)
            line += f". Controller 1 for tracking: {met} of {len(targets)} targets met"
        lines.append(line + ".")
    return "\n".join(lines)


def _controllers_md(doc: dict[str, Any]) -> str:
    rows = []
    for reading, block in doc["controllers"].items():
        for law, c in block["controllers"].items():
            margin = "∞" if c["delay_margin_s"] is None else f"{1e3 * c['delay_margin_s']:.1f}"
            afi_hz = "—" if c["crossover_rad_s"] is None else f"{c['crossover_rad_s'] / (2 * math.pi):.2f}"
            gamma = "—" if c["gamma"] is None else f"{c['gamma']:.3f} ({c['solver']})"
            needed = "—" if c["real_loop_required_s"] is None else \
                f"{1e3 * c['real_loop_required_s']:.1f} ({c['real_loop_bus']})"
            rows.append([c["label"], law, reading, c["source"], f"{c['u_max_n']:.0f}",
                         ", ".join(f"{k:.0f}" for k in c["K"]), gamma, f"{margin} @ {afi_hz} Hz",
                         f"{_ms(c['real_loop_margin_s'])} @ {_num(c['real_loop_crossover_hz'])} Hz", needed,
                         "yes" if c["verification_ok"] else "**no**"])
        for law, why in block["missing"].items():
            rows.append([LAW_INFO[law].label if law in LAW_INFO else law, law, reading, why] + [""] * 7)
    table = md_table(["controller", "law", "reading", "file", "u_max (N)", "K (N per vy, r_err, ∫r_err)",
                      "γ (solver)", "AFI delay margin (ms) @ crossover", "real-loop margin (ms) @ crossover",
                      "needed: worst-case loop delay + T/2 (ms, bus)", "verified"], rows)
    return table + "\n\n" + (
        "- **AFI margin**: Fyf taken as the input of the design model, a pure delay; min over the λ grid.\n"
        "- **Real-loop margin**: the loop the ECUs run, linearised — front and rear tyre stiffness, the 5 ms "
        "actuator, the law and its inner force loop (eq. (49) PI) in discrete time at the controller period, "
        "the samples the command is computed from, the command taking effect a loop delay later and held for a "
        "period. It is the largest loop delay (sampling → command in effect, what the vehicle ECU measures) at "
        "which that loop is still stable, min over λ; the crossover is the frequency it would ring at there. "
        "A controller is verified when its real-loop margin covers the bus's worst-case loop delay plus half a "
        "period (an allowance for the delay varying from frame to frame).")


def _controller2_md(doc: dict[str, Any]) -> str:
    """Why the paper-tuned LQR rings: its effective delay against its real-loop margin, and the frequency."""
    lines = []
    for reading, block in doc["controllers"].items():
        c = block["controllers"].get("lqr-paper")
        runs = [r for r in doc["runs"] if r["law"] == "lqr-paper" and r["reading"] == reading
                and r["network"] == cl.DELAYED and r.get("plant", "st") == "st"]
        if c is None or not runs or c["real_loop_margin_s"] is None:
            continue
        period = doc["controller_period_s"]
        for r in runs:
            m, d = r["metrics"], r["metrics"]["loop_delay_s"]
            if d.get("median_s") is None:
                continue
            ring = m.get("ringing_prediction") or {}
            measured = f"{m['fyf_hf_peak_hz']:.2f} Hz" if m["fyf_hf_peak_hz"] else "none"
            lines.append(
                f"- **{reading}, {r['manoeuvre']}**: loop delay {_ms(d['min_s'])}–{_ms(d['max_s'])} ms (median "
                f"{_ms(d['median_s'])}), so with the hold the plant sees on average "
                f"{_ms(d['median_s'] + period / 2)} ms (up to {_ms(d['max_s'] + period)} ms) against a real-loop "
                f"margin of {_ms(c['real_loop_margin_s'])} ms (AFI model: {_ms(c['delay_margin_s'])} ms). "
                f"Fyf rings at {measured} (Fyf > 3 Hz after steering: {_num(m['fyf_hf_rms_n'], '.0f')} N RMS); the "
                f"real loop crosses over at {_num(c['real_loop_crossover_hz'])} Hz at its margin, and at the "
                f"measured median loop delay the saturated loop (describing function of the ±u_max clamp: the "
                f"gain that makes it marginal, ×{_num(ring.get('gain_factor'))}) rings at "
                f"{_num(ring.get('frequency_hz'))} Hz.")
    if not lines:
        return ""
    return "## Controller 2 on the delayed network: why it oscillates\n\n" + "\n".join(lines)


def _networks_md(doc: dict[str, Any]) -> str:
    rows, notes = [], []
    tau = min((c["tau_max_s"] for b in doc["controllers"].values() for c in b["controllers"].values()),
              default=None)
    for net, block in doc["networks"].items():
        b, obs, p = block["budget"], block["observed"], block["preset"]
        total = b["total_s"]
        exceeds_tau = "—" if tau is None else ("yes" if total is None or total > tau else "no")
        within = "—" if obs["max_s"] is None or total is None else ("yes" if obs["max_s"] <= total else "**NO**")
        rows.append([net, f"{p['bitrate'] // 1000}", "yes" if p["restbus"] else "no",
                     f"{_ms(b['sensor_wcrt_s'])} + {_ms(b['task_wait_s'])} + {_ms(b['command_wcrt_s'])}",
                     _ms(total), _delays(obs), within, _ms(tau), exceeds_tau])
        if not b["assumes_no_errors"]:
            notes.append(f"- `{net}` injects bit errors: the analysis assumes none, so it does not bound it.")
    bad = [r["id"] for r in doc["runs"] if r["metrics"]["loop_delay_trace"]["agrees"] is False]
    unjudged = any(r["metrics"]["loop_delay_trace"]["agrees"] is None for r in doc["runs"])
    agree = "agree with the vehicle ECU's own statistics in every run." if not bad else \
        f"disagree with the vehicle ECU in runs {', '.join(bad)}."
    if unjudged:  # a network without echo: a trace cannot tell which sample a command used
        agree = "are matched to the newest sensor frame before each command: the network's command has no echo, " \
                "so they cannot be checked against the vehicle ECU's own statistics."
    notes.append("- The histogram of these delays is `figures/loop_delay_histogram.png`; it is read back from the "
                 "traces, which " + agree)
    notes.append("- Worst case = sensor frame response + one sampling period (the newest sample may just have "
                 "been missed) + command frame response (revised Davis et al. 2007 analysis of the frames the "
                 "preset puts on the bus) + bit rounding. A command then stays in effect for up to a further "
                 "period: as a sampled-data loop the plant sees up to that much more.")
    header = ["network", "kbit/s", "restbus", "sensor + sampling + command (ms)", "worst case (ms)",
              "measured min / median / p99 / max (ms)", "max ≤ worst case", "τ̄ (ms)", "bus can exceed τ̄"]
    return md_table(header, rows) + "\n\n" + "\n".join(notes)


def _manoeuvre_md(doc: dict[str, Any], man: str, reading: str, title: str, plant: str = "st") -> str:
    runs = [r for r in doc["runs"] if r["manoeuvre"] == man and r["reading"] == reading
            and r.get("plant", "st") == plant]
    if not runs:
        return ""
    u_max = runs[0]["metrics"]["u_max_n"]
    floors = doc.get("floors", {}) if plant == "st" else doc["plants"][plant]["floors"]
    floor = floors.get(reading, {}).get(man)
    rows = []
    if floor:
        rows.append(["**tracking floor** (|Fyf| ≤ u_max, full preview)", "—",
                     f"{floor['rms_yaw_error_deg_s']:.3f}", "1×", f"{floor['peak_yaw_error_deg_s']:.2f}"]
                    + ["—"] * 6)
    for r in runs:
        m = r["metrics"]
        hf = _num(m["fyf_hf_rms_n"], ".1f")
        if oscillates(m["fyf_hf_rms_n"], u_max):
            hf += f" ({m['fyf_hf_peak_hz']:.1f} Hz)"
        ratio = "—" if not floor or floor["rms_yaw_error_deg_s"] < FLOOR_ZERO_DEG_S else \
            f"{m['rms_yaw_error_deg_s'] / floor['rms_yaw_error_deg_s']:.1f}×"
        rows.append([LAW_INFO[r["law"]].label if r["law"] in LAW_INFO else r["law"], r["network"],
                     _num(m["rms_yaw_error_deg_s"], ".3f"), ratio, _num(m["peak_yaw_error_deg_s"]),
                     _num(m["max_abs_vy_m_s"], ".3f"), _num(m["max_abs_ay_m_s2"]), f"{m['max_abs_fyf_n']:.0f}",
                     _num(m["time_at_saturation_s"], ".3f"), hf, _delays(m["loop_delay_s"])])
    header = ["controller", "network", "RMS yaw err (deg/s)", "RMS / floor", "peak yaw err (deg/s)",
              "peak |vy| (m/s)",
              "peak |ay| (m/s²)", "peak |Fyf| (N)", "time at saturation (s)", "Fyf > 3 Hz after steering, RMS (N)",
              "loop delay min / median / p99 / max (ms)"]
    on = "" if plant == "st" else f", plant {plant}"
    table = md_table(header, rows)
    ended = [f"- **{r['law']} / {r['network']}: the plant left its valid range at t = "
             f"{r['metrics']['plant_event']['t_s']:.3f} s ({r['metrics']['plant_event']['what']}); the run ended "
             "there, and its numbers are those of the run up to then.**"
             for r in runs if r["metrics"].get("plant_event")]
    return f"### {title}{on}, {reading} reading (|Fyf| ≤ {u_max:.0f} N)\n\n" + table + \
        ("\n\n" + "\n".join(ended) if ended else "")


def _plant_md(doc: dict[str, Any], plant: str, titles: dict[str, str]) -> str:
    """The claims, margins, floors and runs on ``plant`` beside the single-track plant's."""
    block = doc["plants"][plant]
    out = [f"## On a plant the design never saw: {plant}", "", PLANT_INTRO, ""]
    verdicts = {(c["id"], c["reading"], c.get("plant", "st")): c for c in doc["claims"]}
    rows, fails, holds = [], [], []
    for c in doc["claims"]:
        if c.get("plant", "st") != "st":
            continue
        other = verdicts.get((c["id"], c["reading"], plant))
        if other is None:
            continue
        rows.append([c["statement"], c["reading"], f"**{c['verdict']}**", f"**{other['verdict']}**",
                     other["evidence"] or "—"])
        good = (cl.REPRODUCED, cl.TARGET_MET)
        if c["verdict"] in good and other["verdict"] not in good:
            fails.append(f"{c['statement']} ({c['reading']}): {other['verdict']} on {plant}")
        elif c["verdict"] in good:
            holds.append(f"{c['id']} ({c['reading']})")
    out += ["### The claims on both plants", "",
            md_table(["claim", "reading", "single track", plant, f"numbers on {plant}"], rows), ""]
    out.append("**Holding on the single-track plant and failing on " + plant + ":** "
               + ("; ".join(fails) + "." if fails else "none."))
    out += ["", f"**Holding on both:** {', '.join(holds) if holds else 'none'}.", ""]
    out += ["### Real-loop margin on both plants", "", _plant_margins_md(doc, plant), ""]
    out += ["### Tracking floor", "", f"On {plant}: {block['floor_definition']}. Its numbers are in each run "
            "table below (first row) and in `metrics.json` (`plants`).", ""]
    out += [f"### Runs on {plant}", ""]
    for reading in doc["config"]["readings"]:
        for man in doc["config"]["manoeuvres"]:
            table = _manoeuvre_md(doc, man, reading, titles.get(man, man), plant)
            if table:
                out += [table, "", _body_md(doc, man, reading, plant), ""]
    return "\n".join(out).rstrip()


PLANT_INTRO = (
    "The CommonRoad multi-body model (commonroad-vehicle-models, Althoff and Würsching 2020): 29 states, the body's "
    "roll and pitch, unsprung masses, load transfer, wheel spin and a PAC2002 tyre at each wheel, with the "
    "paper's car in MB form (its mass, yaw inertia, centre of mass, track and axle cornering stiffnesses; the rest "
    "the BMW 320i's) unless the plant names another car. The controllers were designed on the single-track model "
    "and never saw it. The speed is no longer imposed: a cruise controller holds the scenario's speed with MB's "
    "acceleration input, and the sensors report what MB says (Figure 5 shows vx move); the body rolls and the "
    "loads move between the wheels (the roll and load-transfer figures). Every claim below is judged on both "
    "plants by the same rules.")


def _plant_margins_md(doc: dict[str, Any], plant: str) -> str:
    rows = []
    for reading, laws in doc["plants"][plant]["real_loop"].items():
        controllers = doc["controllers"].get(reading, {}).get("controllers", {})
        for law, m in laws.items():
            c = controllers.get(law, {})
            needed = c.get("real_loop_required_s")
            on = m["plant"]["loop_delay_margin_s"]
            covers = "—" if needed is None or on is None else ("yes" if on >= needed else "**no**")
            rows.append([c.get("label", law), reading, _ms(c.get("real_loop_margin_s")),
                         _ms(m["st"]["loop_delay_margin_s"]), _ms(on), _ms(m["eaten_s"]),
                         f"{_num(m['st']['crossover_hz'])} / {_num(m['plant']['crossover_hz'])}",
                         "—" if needed is None else f"{1e3 * needed:.1f} ({c.get('real_loop_bus')})", covers])
    table = md_table(["controller", "reading", "single track, analytical, min over λ (ms)",
                      "single track, numerical, λ = 0 (ms)", f"{plant}, numerical (ms)", "eaten by the mismatch (ms)",
                      f"crossover single track / {plant} (Hz)", "needed (ms, bus)", f"{plant} covers it"], rows)
    return table + "\n\n" + (
        "Both numerical margins linearise the code that runs — the plant with its actuator, the law, its inner force "
        "loop, the samples taken at the period's start and the command taking effect a loop delay later and held — "
        "by central differences over one controller period, at straight running at the scenario's speed "
        "(`canhil.paper.plant_margin`). On the single-track plant that gives the analytical real-loop margin at "
        "λ = 0; the difference between the two plants is what the model mismatch eats.")


def _body_md(doc: dict[str, Any], man: str, reading: str, plant: str) -> str:
    runs = [r for r in doc["runs"] if r["manoeuvre"] == man and r["reading"] == reading and r.get("plant") == plant
            and r["metrics"].get("body")]
    rows = [[LAW_INFO[r["law"]].label if r["law"] in LAW_INFO else r["law"], r["network"],
             f"{r['metrics']['body']['vx_min_m_s']:.3f} – {r['metrics']['body']['vx_max_m_s']:.3f}",
             _num(r["metrics"]["body"]["peak_roll_deg"]), f"{r['metrics']['body']['peak_axle_load_transfer_n']:.0f}",
             f"{r['metrics']['body']['min_tyre_load_n']:.0f}"] for r in runs]
    return md_table(["controller", "network", "vx (m/s)", "peak roll (deg)", "peak axle load transfer (N)",
                     "least tyre load (N)"], rows)


def _claims_md(doc: dict[str, Any]) -> str:
    rows = [[c["statement"], c["reading"], f"**{c['verdict']}**", c["evidence"] or "—"] for c in doc["claims"]
            if c.get("plant", "st") == "st"]
    lines = [md_table(["claim", "reading", "verdict", "numbers from this run"], rows), ""]
    for title, verdicts in (("Reproduced", (cl.REPRODUCED,)), ("Not reproduced", (cl.NOT_REPRODUCED,)),
                            ("Tracking design targets met", (cl.TARGET_MET,)),
                            ("Tracking design targets missed", (cl.TARGET_MISSED,)),
                            ("Not run here", (cl.NOT_RUN,))):
        hits = [f"{c['statement']} ({c['reading']})" for c in doc["claims"] if c["verdict"] in verdicts
                and c.get("plant", "st") == "st"]
        if hits:
            lines.append(f"**{title}:** " + "; ".join(hits) + ".")
            lines.append("")
    return "\n".join(lines).rstrip()


def _definitions_md(doc: dict[str, Any]) -> str:
    d = doc["definitions"]
    return "\n".join([
        f"- **Fyf > 3 Hz after steering** (the oscillation measure): {d['fyf_hf_rms_n']}. A loop oscillates when it "
        f"exceeds {100 * d['oscillation_fraction']:.0f} % of u_max; the dominant frequency is given then.",
        f"- **Time at saturation**: {d['time_at_saturation_s']}.",
        f"- **Loop delay**: {d['loop_delay_s']}.",
        "- **RMS / peak yaw-rate error**: r − r_d over the whole run on the 1 ms grid (r_d from eq. (50)).",
        f"- **Close to the reference**: peak |r − r_d| ≤ {100 * d['tracking_fraction']:.0f} % of peak |r_d|.",
        f"- **ay ≈ {d['ay_paper_m_s2']} m/s²**: peak |ay| within {100 * d['ay_tolerance']:.0f} % of it for "
        "Controllers 1 and 2 in every manoeuvre (either network).",
        f"- **Tracking floor**: the least RMS (and, separately, peak) yaw-rate error any controller could reach "
        "with |Fyf| ≤ u_max and the whole manoeuvre known in advance: an optimal-control problem on the single-track "
        "plant (Fiala rear tyre, sequential convex programming, cvxpy), no delay. Controller 1 for tracking aims at "
        f"an RMS error within {d['floor_ratio_target']} × the floor in the single lane change.",
    ])
