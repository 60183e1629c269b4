"""The paper's claims (and the tracking design's targets), judged from this run's numbers.

Each claim is a row of :data:`CLAIMS`: a statement and a function that looks at the runs of one reading of
u1max and returns a verdict with the numbers behind it. Nothing here is a stored result: thresholds are the
only constants, and each is defined next to the claim it decides. Tracking claims are read against the
tracking floor (:mod:`canhil.paper.floor`, computed in the same invocation): where even the floor misses a
threshold, no controller can meet it, and the evidence says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from canhil.control.measures import oscillates, oscillation_limit
from canhil.paper.experiment import IMPROVED, ControllerSet, RunKey
from canhil.vehicle.params import VehicleParams

DELAYED, IDEAL = "loaded", "ideal"
AY_PAPER_M_S2 = 2.5  # the paper's Figure 8: "ay = 2.5 m/s², close to μg"
AY_TOLERANCE = 0.10  # reproduced when the peak |ay| is within 10 % of it
TRACKING_FRACTION = 0.20  # "close to the reference": peak |r − r_d| ≤ 20 % of peak |r_d|
FLOOR_RATIO_TARGET = 1.5  # the tracking design's RMS yaw-rate error within 1.5 × the floor (single lane change)
FLOOR_MANOEUVRE = "slc"

REPRODUCED, NOT_REPRODUCED, NOT_RUN = "reproduced", "not reproduced", "not run"
TARGET_MET, TARGET_MISSED = "met", "missed"


@dataclass(frozen=True)
class Claim:
    id: str
    reading: str
    statement: str
    verdict: str
    evidence: str
    plant: str = "st"

    def to_dict(self) -> dict[str, str]:
        return {"id": self.id, "reading": self.reading, "plant": self.plant, "statement": self.statement,
                "verdict": self.verdict, "evidence": self.evidence}


class Runs:
    """The measures of one reading's runs on one plant, by (manoeuvre, law, network)."""

    def __init__(self, measures: dict[RunKey, dict[str, Any]], reading: str, manoeuvres: tuple[str, ...],
                 controllers: ControllerSet, floors: dict[str, Any] | None = None, plant: str = "st") -> None:
        self.m = {(k.manoeuvre, k.law, k.network): v for k, v in measures.items()
                  if k.reading == reading and k.plant == plant}
        self.floors = floors or {}  # manoeuvre → Floor of this reading
        self.reading = reading
        self.manoeuvres = manoeuvres
        self.controllers = controllers
        self.networks = tuple(dict.fromkeys(net for _, _, net in self.m))

    def get(self, man: str, law: str, net: str) -> dict[str, Any] | None:
        return self.m.get((man, law, net))

    def all_of(self, law: str, net: str) -> list[tuple[str, dict[str, Any]]] | None:
        """(manoeuvre, measures) for every manoeuvre, or None if any of them was not run."""
        rows = [(man, self.get(man, law, net)) for man in self.manoeuvres]
        return None if not rows or any(r is None for _, r in rows) else rows  # type: ignore[return-value]


Verdict = tuple[bool | None, str]


def _oscillates(m: dict[str, Any]) -> bool:
    return oscillates(m["fyf_hf_rms_n"], m["u_max_n"])


def _osc_text(man: str, m: dict[str, Any]) -> str:
    if m["fyf_hf_rms_n"] is None:
        return f"{man}: steering never ends"
    freq = f" at {m['fyf_hf_peak_hz']:.1f} Hz" if _oscillates(m) else ""
    return f"{man}: {m['fyf_hf_rms_n']:.1f} N{freq}"


def _osc_limit(rows: list[tuple[str, dict[str, Any]]]) -> str:
    return f"(oscillation above {oscillation_limit(rows[0][1]['u_max_n']):.0f} N)"


def _oscillation(law: str, net: str, *, expected: bool) -> Callable[[Runs], Verdict]:
    """Verdict: ``law`` on ``net`` oscillates (``expected=True``) or not, in every manoeuvre."""
    def judge(runs: Runs) -> Verdict:
        rows = runs.all_of(law, net)
        if rows is None or any(m["fyf_hf_rms_n"] is None for _, m in rows):
            return None, "" if rows is None else "the steering does not end before the run does"
        ok = all(_oscillates(m) == expected for _, m in rows)
        return ok, "Fyf HF RMS " + ", ".join(_osc_text(man, m) for man, m in rows) + " " + _osc_limit(rows)
    return judge


def _within_limit(law: str, nets: tuple[str, ...] | None = None, *,
                  demand: bool = False) -> Callable[[Runs], Verdict]:
    """Peak |Fyf| (``demand``: the commanded Fyf) ≤ u_max for ``law`` on ``nets`` (None: every network that
    was run) in every manoeuvre."""
    key, what = ("max_abs_fyf_demand_n", "peak |Fyf demand| ") if demand else ("max_abs_fyf_n", "peak |Fyf| ")

    def judge(runs: Runs) -> Verdict:
        parts, ok = [], True
        for net in nets if nets is not None else runs.networks:
            rows = runs.all_of(law, net)
            if rows is None:
                return None, ""
            for man, m in rows:
                ok &= m[key] <= m["u_max_n"] + 1e-6
                parts.append(f"{man}/{net}: {m[key]:.0f} N")
        if not parts:
            return None, ""
        return ok, what + ", ".join(parts) + f" (limit {runs.controllers.params.u_max:.0f} N)"
    return judge


def _ideal_calm(runs: Runs) -> Verdict:
    texts, ok = [], True
    for law in ("hinf", "lqr-paper"):
        rows = runs.all_of(law, IDEAL)
        if rows is None or any(m["fyf_hf_rms_n"] is None for _, m in rows):
            return None, ""
        ok &= not any(_oscillates(m) for _, m in rows)
        texts.append(f"{law}: " + ", ".join(_osc_text(man, m) for man, m in rows))
    cf = runs.controllers.files["lqr-paper"]
    delay = max(m["loop_delay_s"]["max_s"] or 0.0 for _, m in runs.all_of("lqr-paper", IDEAL) or [])
    real = cf.verification.get("real_loop", {})
    return ok, (f"Fyf HF RMS on ideal, {'; '.join(texts)}. The paper's ideal case has no delay at all; here the "
                f"loop delay still reaches {1e3 * delay:.1f} ms (plus the hold of one period), against the "
                f"lqr-paper real-loop margin of {1e3 * real.get('loop_delay_margin_s', math.nan):.1f} ms")


def _floor_text(runs: Runs, man: str, m: dict[str, Any]) -> str:
    floor = runs.floors.get(man)
    if floor is None:
        return ""
    text = f" (floor {floor.rms_deg_s:.3f} RMS / {floor.peak_deg_s:.2f} peak)"
    if floor.peak_deg_s > TRACKING_FRACTION * m["peak_yaw_ref_deg_s"]:
        text += " — impossible for any controller: even the floor's peak error exceeds the threshold"
    return text


def _tracks_close(law: str) -> Callable[[Runs], Verdict]:
    """Peak |r − r_d| ≤ TRACKING_FRACTION of peak |r_d| for ``law`` on the delayed network, every manoeuvre."""
    def judge(runs: Runs) -> Verdict:
        rows = runs.all_of(law, DELAYED)
        if rows is None:
            return None, ""
        ok = all(m["peak_yaw_error_deg_s"] <= TRACKING_FRACTION * m["peak_yaw_ref_deg_s"] for _, m in rows)
        parts = [f"{man}: peak |r − r_d| {m['peak_yaw_error_deg_s']:.2f} deg/s of peak |r_d| "
                 f"{m['peak_yaw_ref_deg_s']:.2f} deg/s, RMS {m['rms_yaw_error_deg_s']:.3f} deg/s"
                 + _floor_text(runs, man, m) for man, m in rows]
        return ok, "; ".join(parts) + f" (close: within {100 * TRACKING_FRACTION:.0f} %)"
    return judge


def ay_bound(params: VehicleParams) -> float:
    """Steady-state |ay| when |Fyf| ≤ u_max: Fyf·l/lr is the total lateral force, so |ay| ≤ u_max·l/(lr·m)."""
    return params.u_max * params.l / (params.lr * params.m)


def _ay_paper(runs: Runs) -> Verdict:
    peaks = []
    for law in ("hinf", "lqr-paper"):
        for man in runs.manoeuvres:
            ms = [m for m in (runs.get(man, law, net) for net in (IDEAL, DELAYED)) if m is not None]
            if ms:
                peaks.append((law, man, max(m["max_abs_ay_m_s2"] for m in ms)))
    if not peaks:
        return None, ""
    ok = all(abs(p - AY_PAPER_M_S2) <= AY_TOLERANCE * AY_PAPER_M_S2 for _, _, p in peaks)
    p = runs.controllers.params
    best_key = max(runs.m, key=lambda k: runs.m[k]["max_abs_ay_m_s2"])
    text = ", ".join(f"{law}/{man} {a:.2f}" for law, man, a in peaks)
    return ok, (f"peak |ay| (m/s²) {text} (largest of any run: {runs.m[best_key]['max_abs_ay_m_s2']:.2f}, "
                f"{'/'.join(best_key)}); with |Fyf| ≤ {p.u_max:.0f} N the steady bound u_max·l/(lr·m) is "
                f"{ay_bound(p):.2f} m/s² (μg = {p.mu * 9.81:.2f})")


def _near_floor(runs: Runs) -> Verdict:
    m, floor = runs.get(FLOOR_MANOEUVRE, IMPROVED, DELAYED), runs.floors.get(FLOOR_MANOEUVRE)
    if m is None or floor is None:
        return None, ""
    ratio = m["rms_yaw_error_deg_s"] / floor.rms_deg_s if floor.rms_deg_s > 0 else math.inf
    return ratio <= FLOOR_RATIO_TARGET, (f"{FLOOR_MANOEUVRE}/{DELAYED}: RMS {m['rms_yaw_error_deg_s']:.3f} deg/s vs "
                                          f"floor {floor.rms_deg_s:.3f} deg/s (ratio {ratio:.2f})")


def _real_loop_margin(runs: Runs) -> Verdict:
    cf = runs.controllers.files.get(IMPROVED)
    if cf is None:
        return None, runs.controllers.missing.get(IMPROVED, "")
    real = cf.verification.get("real_loop")
    if real is None:
        return False, "the controller file has no real-loop verification"
    return bool(real["ok"]), (
        f"real-loop margin {1e3 * real['loop_delay_margin_s']:.1f} ms (min over {len(real['per_lambda'])} lambda "
        f"values, crossover {real['crossover_hz']:.2f} Hz) vs {1e3 * real['required_s']:.1f} ms needed on "
        f"{real['bus']} ({1e3 * real['worst_case_loop_delay_s']:.1f} ms worst-case loop delay + half a period)")


@dataclass(frozen=True)
class ClaimSpec:
    id: str
    statement: str
    judge: Callable[[Runs], Verdict]
    target: bool = False  # our own target (met/missed) rather than the paper's claim (reproduced or not)


CLAIMS: tuple[ClaimSpec, ...] = (
    ClaimSpec("c1-within-limit", "Controller 1 keeps |Fyf| within the limit on the delayed network",
              _within_limit("hinf", (DELAYED,))),
    ClaimSpec("c1-no-oscillation", "Controller 1 does not oscillate on the delayed network",
              _oscillation("hinf", DELAYED, expected=False)),
    ClaimSpec("c2-oscillates", "Controller 2 (the LQR as the paper tuned it) oscillates on the delayed network",
              _oscillation("lqr-paper", DELAYED, expected=True)),
    ClaimSpec("bryson-no-oscillation", "The Bryson-tuned LQR does not oscillate on the delayed network",
              _oscillation("lqr", DELAYED, expected=False)),
    ClaimSpec("ideal-no-oscillation", "On the ideal network neither Controller 1 nor Controller 2 oscillates",
              _ideal_calm),
    ClaimSpec("c1-tracks", "Controller 1's yaw rate is close to the reference on the delayed network",
              _tracks_close("hinf")),
    ClaimSpec("ay-2.5", "The lateral acceleration reaches about 2.5 m/s² (close to μg) with both controllers",
              _ay_paper),
    ClaimSpec("tracking-close", "Controller 1 for tracking: yaw rate close to the reference on the delayed "
              "network in every manoeuvre", _tracks_close(IMPROVED), target=True),
    ClaimSpec("tracking-near-floor", "Controller 1 for tracking: RMS yaw-rate error within 1.5 x the tracking "
              "floor in the single lane change on the delayed network", _near_floor, target=True),
    ClaimSpec("tracking-real-margin", "Controller 1 for tracking: real-loop margin covers the worst-case loop "
              "delay of the bus it is certified for plus half a period", _real_loop_margin, target=True),
    ClaimSpec("tracking-demand-within-limit", "Controller 1 for tracking keeps |Fyf demand| within u_max on every "
              "network", _within_limit(IMPROVED, demand=True), target=True),
    ClaimSpec("tracking-no-oscillation", "Controller 1 for tracking does not oscillate on the delayed network",
              _oscillation(IMPROVED, DELAYED, expected=False), target=True),
)


def _ended_early(runs: Runs) -> str:
    """The runs whose plant left its valid range (their numbers stop there): named in every verdict's evidence."""
    ended = [f"{'/'.join(key)} at {m['plant_event']['t_s']:.3f} s ({m['plant_event']['what']})"
             for key, m in sorted(runs.m.items()) if m.get("plant_event")]
    return f"; the plant left its valid range in {', '.join(ended)}" if ended else ""


def evaluate(measures: dict[RunKey, dict[str, Any]], controllers: dict[str, ControllerSet],
             manoeuvres: tuple[str, ...], floors: dict[tuple[str, str], Any] | None = None,
             plants: tuple[str, ...] = ("st",)) -> list[Claim]:
    """Every claim under every reading that was run, on every plant; ``floors`` by (reading, manoeuvre) for the
    single-track plant, by (plant, reading, manoeuvre) for the others."""
    out = []
    for plant in plants:
        for reading, cset in controllers.items():
            mine = {key[-1]: f for key, f in (floors or {}).items()
                    if key[:-1] == ((reading,) if plant == "st" else (plant, reading))}
            runs = Runs(measures, reading, manoeuvres, cset, mine, plant)
            ended = _ended_early(runs)
            for spec in CLAIMS:
                ok, evidence = spec.judge(runs)
                if ended and ok is not None:
                    ok, evidence = False, evidence + ended  # a run that stopped cannot support a claim
                if ok is None:
                    verdict = NOT_RUN
                elif spec.target:
                    verdict = TARGET_MET if ok else TARGET_MISSED
                else:
                    verdict = REPRODUCED if ok else NOT_REPRODUCED
                out.append(Claim(spec.id, reading, spec.statement, verdict, evidence, plant))
    return out
