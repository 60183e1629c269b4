"""The paper's claims (and the improved design's targets), judged from this run's numbers.

Each claim is a row of :data:`CLAIMS`: a statement and a function that looks at the runs of one reading of
u1max and returns a verdict with the numbers behind it. Nothing here is a stored result: thresholds are the
only constants, and each is defined next to the claim it decides.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from canhil.paper.experiment import IMPROVED, ControllerSet, RunKey

DELAYED, IDEAL = "loaded", "ideal"
OSCILLATION_FRACTION = 0.05  # Fyf above 3 Hz after steering, RMS > 5 % of u_max: the loop oscillates
AY_PAPER_M_S2 = 2.5  # the paper's Figure 8: "ay = 2.5 m/s², close to μg"
AY_TOLERANCE = 0.10  # reproduced when the peak |ay| is within 10 % of it
TRACKING_FRACTION = 0.20  # "close to the reference": peak |r − r_d| ≤ 20 % of peak |r_d|
RMS_RATIO_TARGET = 0.5  # the improved design at least halves Controller 1's RMS yaw-rate error

REPRODUCED, NOT_REPRODUCED, NOT_RUN = "reproduced", "not reproduced", "not run"
TARGET_MET, TARGET_MISSED = "met", "missed"


@dataclass(frozen=True)
class Claim:
    id: str
    reading: str
    statement: str
    verdict: str
    evidence: str

    def to_dict(self) -> dict[str, str]:
        return {"id": self.id, "reading": self.reading, "statement": self.statement, "verdict": self.verdict,
                "evidence": self.evidence}


class Runs:
    """The measures of one reading's runs, by (manoeuvre, law, network)."""

    def __init__(self, measures: dict[RunKey, dict[str, Any]], reading: str, manoeuvres: tuple[str, ...],
                 controllers: ControllerSet) -> None:
        self.m = {(k.manoeuvre, k.law, k.network): v for k, v in measures.items() if k.reading == reading}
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
    return m["fyf_hf_rms_n"] is not None and m["fyf_hf_rms_n"] > OSCILLATION_FRACTION * m["u_max_n"]


def _osc_text(man: str, m: dict[str, Any]) -> str:
    if m["fyf_hf_rms_n"] is None:
        return f"{man}: steering never ends"
    freq = f" at {m['fyf_hf_peak_hz']:.1f} Hz" if _oscillates(m) else ""
    return f"{man}: {m['fyf_hf_rms_n']:.1f} N{freq}"


def _osc_limit(rows: list[tuple[str, dict[str, Any]]]) -> str:
    return f"(oscillation above {OSCILLATION_FRACTION * rows[0][1]['u_max_n']:.0f} N)"


def _oscillation(law: str, net: str, *, expected: bool) -> Callable[[Runs], Verdict]:
    """Verdict: ``law`` on ``net`` oscillates (``expected=True``) or not, in every manoeuvre."""
    def judge(runs: Runs) -> Verdict:
        rows = runs.all_of(law, net)
        if rows is None or any(m["fyf_hf_rms_n"] is None for _, m in rows):
            return None, "" if rows is None else "the steering does not end before the run does"
        ok = all(_oscillates(m) == expected for _, m in rows)
        return ok, "Fyf HF RMS " + ", ".join(_osc_text(man, m) for man, m in rows) + " " + _osc_limit(rows)
    return judge


def _within_limit(law: str, nets: tuple[str, ...] | None = None) -> Callable[[Runs], Verdict]:
    """Peak |Fyf| ≤ u_max for ``law`` on ``nets`` (None: every network that was run) in every manoeuvre."""
    def judge(runs: Runs) -> Verdict:
        parts, ok = [], True
        for net in nets if nets is not None else runs.networks:
            rows = runs.all_of(law, net)
            if rows is None:
                return None, ""
            for man, m in rows:
                ok &= m["max_abs_fyf_n"] <= m["u_max_n"]
                parts.append(f"{man}/{net}: {m['max_abs_fyf_n']:.0f} N")
        if not parts:
            return None, ""
        return ok, "peak |Fyf| " + ", ".join(parts) + f" (limit {runs.controllers.params.u_max:.0f} N)"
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
    return ok, (f"Fyf HF RMS on ideal, {'; '.join(texts)}. The paper's ideal case has no delay at all; here the "
                f"loop delay still reaches {1e3 * delay:.1f} ms plus the sampled-data hold, against the "
                f"lqr-paper delay margin of {1e3 * cf.delay_margin_s:.1f} ms")


def _tracks(runs: Runs) -> Verdict:
    rows = runs.all_of("hinf", DELAYED)
    if rows is None:
        return None, ""
    ok = all(m["peak_yaw_error_deg_s"] <= TRACKING_FRACTION * m["peak_yaw_ref_deg_s"] for _, m in rows)
    parts = [f"{man}: peak |r − r_d| {m['peak_yaw_error_deg_s']:.2f} deg/s of peak |r_d| "
             f"{m['peak_yaw_ref_deg_s']:.2f} deg/s, RMS {m['rms_yaw_error_deg_s']:.2f} deg/s" for man, m in rows]
    return ok, "; ".join(parts) + f" (close: within {100 * TRACKING_FRACTION:.0f} %)"


def ay_bound(params: Any) -> float:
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


def _improved_rms(runs: Runs) -> Verdict:
    parts, ok = [], True
    for net in (IDEAL, DELAYED):
        base, new = runs.all_of("hinf", net), runs.all_of(IMPROVED, net)
        if base is None or new is None:
            continue
        for (man, b), (_, n) in zip(base, new):
            ratio = n["rms_yaw_error_deg_s"] / b["rms_yaw_error_deg_s"] if b["rms_yaw_error_deg_s"] else math.inf
            ok &= ratio <= RMS_RATIO_TARGET
            parts.append(f"{man}/{net}: {n['rms_yaw_error_deg_s']:.3f} vs {b['rms_yaw_error_deg_s']:.3f} deg/s "
                         f"(ratio {ratio:.2f})")
    if not parts:
        return None, ""
    return ok, "RMS yaw-rate error improved vs Controller 1: " + "; ".join(parts)


def _improved_margin(runs: Runs) -> Verdict:
    cf = runs.controllers.files.get(IMPROVED)
    if cf is None:
        return None, runs.controllers.missing.get(IMPROVED, "")
    rows = cf.verification.get("per_lambda", [])
    margins = [math.inf if r["delay_margin_s"] is None else r["delay_margin_s"] for r in rows]
    if not margins:
        return False, "the controller file's verification has no per-lambda rows"
    worst = min(margins)
    return all(m >= cf.tau_max for m in margins), (
        f"delay margin min over {len(margins)} lambda values {1e3 * worst:.1f} ms vs tau_max "
        f"{1e3 * cf.tau_max:.0f} ms (controller file verification)")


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
    ClaimSpec("c1-tracks", "Controller 1's yaw rate is close to the reference on the delayed network", _tracks),
    ClaimSpec("ay-2.5", "The lateral acceleration reaches about 2.5 m/s² (close to μg) with both controllers",
              _ay_paper),
    ClaimSpec("improved-halves-rms", "The improved design at least halves Controller 1's RMS yaw-rate error "
              "in every manoeuvre", _improved_rms, target=True),
    ClaimSpec("improved-delay-margin", "The improved design keeps a delay margin of at least tau_max for "
              "every lambda", _improved_margin, target=True),
    ClaimSpec("improved-within-limit", "The improved design keeps |Fyf| within the limit on every network",
              _within_limit(IMPROVED), target=True),
)


def evaluate(measures: dict[RunKey, dict[str, Any]], controllers: dict[str, ControllerSet],
             manoeuvres: tuple[str, ...]) -> list[Claim]:
    """Every claim under every reading that was run."""
    out = []
    for reading, cset in controllers.items():
        runs = Runs(measures, reading, manoeuvres, cset)
        for spec in CLAIMS:
            ok, evidence = spec.judge(runs)
            if ok is None:
                verdict = NOT_RUN
            elif spec.target:
                verdict = TARGET_MET if ok else TARGET_MISSED
            else:
                verdict = REPRODUCED if ok else NOT_REPRODUCED
            out.append(Claim(spec.id, reading, spec.statement, verdict, evidence))
    return out
