"""The verdict on one run: named checks, each passed, failed or skipped, with its measured value and its limit.

One routine, :func:`judge`, serves :func:`canhil.hil.run`, the command line (``--junit``) and the JUnit report.
The checks, in order:

* ``loop_closed`` — the controller steered the car for at least 90 % of the run (the start-up and any fallback
  are the rest): a controller that never leaves INIT has no fallback, so the other checks would not see it;
* ``limits_respected`` — no applied command asked for more than u_max (canhil clamps its own ECU's demands, so
  this fails only for a foreign ECU or a forged command);
* ``no_fallback`` — the vehicle never fell back to the driver's steering, and the controller never to FALLBACK;
* ``no_faults`` — the controller never faulted (the user's controller raised, overran its period, returned
  something else than finite numbers: see :mod:`canhil.ecu.dut`);
* ``no_oscillation`` — the paper's oscillation measure: Fyf above 3 Hz in the window from 0.5 s after the
  steering has ended, RMS at most 5 % of u_max (the paper report's threshold);
* ``tracking`` — the RMS yaw-rate error within ``tracking_factor`` times the tracking floor of the manoeuvre
  (skipped unless a factor is given: the floor assumes full preview, so how close a causal loop with delay gets
  depends on the manoeuvre, and only the user knows what is good enough);
* ``loop_delay_bound`` — the largest measured loop delay within the analytical worst case of the bus
  (:mod:`canhil.ecu.budget`); skipped when the bus has no bound (overloaded, or bit errors injected).

A check is skipped, with the reason, when the run does not tell (``canhil vehicle`` does not know a foreign
controller's u_max unless told with ``--u-max``, nor the controller's own faults).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from canhil.control.measures import OSCILLATION_FRACTION, fyf_oscillation, oscillation_limit  # the one measure
from canhil.hil.floor import Floor

PASSED, FAILED, SKIPPED = "passed", "failed", "skipped"
LOOP_CLOSED_FRACTION = 0.9


@dataclass(frozen=True)
class Check:
    """One named check: ``status`` is ``"passed"``, ``"failed"`` or ``"skipped"``; ``message`` says in one line
    what was measured against what limit, or why it was skipped."""

    name: str
    status: str
    value: float | None
    limit: float | None
    message: str

    @property
    def passed(self) -> bool:
        return self.status == PASSED

    @property
    def failed(self) -> bool:
        return self.status == FAILED

    def __str__(self) -> str:
        return f"{self.status.upper():7s} {self.name}: {self.message}"


@dataclass(frozen=True)
class Verdict:
    """The checks of one run; it passes when none failed (skipped checks do not fail it)."""

    checks: tuple[Check, ...]

    @property
    def passed(self) -> bool:
        return not any(c.failed for c in self.checks)

    @property
    def failed(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if c.failed)

    def __getitem__(self, name: str) -> Check:
        for check in self.checks:
            if check.name == name:
                return check
        raise KeyError(f"no check {name!r} (checks: {', '.join(c.name for c in self.checks)})")

    def __iter__(self) -> Iterator[Check]:
        return iter(self.checks)

    def __str__(self) -> str:
        head = "verdict PASSED" if self.passed else f"verdict FAILED ({', '.join(c.name for c in self.failed)})"
        return "\n".join([head, *(f"  {c}" for c in self.checks)])

    def to_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "checks": [{"name": c.name, "status": c.status, "value": c.value,
                                                   "limit": c.limit, "message": c.message} for c in self.checks]}


def judge(metrics: Mapping[str, Any], series: Mapping[str, np.ndarray] | None, *, floor: Floor | None = None,
          budget: Mapping[str, Any] | None = None, tracking_factor: float | None = None) -> Verdict:
    """The verdict on a run from its summary (``metrics``: the keys of ``canhil sim --json``), its 1 ms series
    (None when not recorded), the tracking floor of its manoeuvre and the loop-delay budget of its bus (default:
    the summary's ``loop_delay_budget``)."""
    if budget is None:
        budget = metrics.get("loop_delay_budget")
    return Verdict((_loop_closed(series), _limits(metrics), _fallback(metrics), _faults(metrics),
                    _oscillation(metrics, series), _tracking(metrics, floor, tracking_factor),
                    _delay_bound(metrics, budget)))


def _check(name: str, ok: bool, value: float | None, limit: float | None, message: str) -> Check:
    return Check(name, PASSED if ok else FAILED, value, limit, message)


def _skip(name: str, reason: str) -> Check:
    return Check(name, SKIPPED, None, None, reason)


def _loop_closed(series: Mapping[str, np.ndarray] | None) -> Check:
    controlled = None if series is None else series.get("controlled")
    if controlled is None or not len(controlled):
        return _skip("loop_closed", "no 1 ms series recorded")
    fraction = float(np.mean(controlled))
    return _check("loop_closed", fraction >= LOOP_CLOSED_FRACTION, fraction, LOOP_CLOSED_FRACTION,
                  f"the controller steered {100 * fraction:.1f} % of the run (at least "
                  f"{100 * LOOP_CLOSED_FRACTION:.0f} %)")


def _limits(metrics: Mapping[str, Any]) -> Check:
    u_max, over = metrics.get("u_max_n"), metrics.get("commands_over_limit")
    if u_max is None or over is None:
        return _skip("limits_respected", "the vehicle does not know the controller's u_max (canhil vehicle --u-max N)")
    return _check("limits_respected", over == 0, over, 0,
                  f"{over} of {metrics.get('commands_applied', 0)} applied commands asked for more than "
                  f"u_max = {u_max:g} N (limit 0)")


def _fallback(metrics: Mapping[str, Any]) -> Check:
    events = metrics.get("fallback_events", {})
    total = sum(v for v in events.values() if isinstance(v, int))
    parts = ", ".join(f"{side} {n}" for side, n in events.items())
    return _check("no_fallback", total == 0, total, 0, f"{total} fallback events ({parts}; limit 0)")


def _faults(metrics: Mapping[str, Any]) -> Check:
    ctl = metrics.get("controller")
    if ctl is None:
        return _skip("no_faults", "the vehicle does not see the controller's own faults (only canhil sim, run and "
                                  "canhil.hil do)")
    dut = ctl.get("dut")
    faults = dut.get("faults", {}) if dut else {}
    count = sum(f["count"] for f in faults.values()) if dut else ctl.get("commands", {}).get("FAULT", 0)
    if not count:
        return _check("no_faults", True, 0, 0, "the controller never faulted (limit 0)")
    first = min(faults.items(), key=lambda kv: kv[1]["first_s"]) if faults else None
    detail = f"; first {first[0]} at {first[1]['first_s']:.3f} s: {first[1]['message']}" if first else ""
    kinds = ", ".join(f"{k} {f['count']}" for k, f in faults.items())
    return _check("no_faults", False, count, 0, f"the controller faulted {count} times ({kinds}){detail}")


def _oscillation(metrics: Mapping[str, Any], series: Mapping[str, np.ndarray] | None) -> Check:
    u_max = metrics.get("u_max_n")
    if u_max is None:
        return _skip("no_oscillation", f"the limit is {100 * OSCILLATION_FRACTION:g} % of the controller's u_max, "
                                       "which the vehicle does not know (canhil vehicle --u-max N)")
    if series is None or "fyf" not in series:
        return _skip("no_oscillation", "no 1 ms series recorded")
    osc = fyf_oscillation(series["t"], series["fyf"], series["steer_request"])
    if osc.rms_n is None:
        return _skip("no_oscillation", "the steering does not end long enough before the run does: no window "
                                       "after it to look for an oscillation")
    limit = oscillation_limit(u_max)
    return _check("no_oscillation", osc.rms_n <= limit, osc.rms_n, limit,
                  f"Fyf above 3 Hz from {osc.window_s[0]:.2f} s: RMS {osc.rms_n:.1f} N, strongest at "
                  f"{osc.peak_hz:.1f} Hz (limit {limit:.1f} N, {100 * OSCILLATION_FRACTION:g} % of u_max)")


def _tracking(metrics: Mapping[str, Any], floor: Floor | None, factor: float | None) -> Check:
    if floor is None:
        return _skip("tracking", "the tracking floor of this run is not known")
    rms = metrics["rms_yaw_error_deg_s"]
    ratio = rms / floor.rms_yaw_error_deg_s if floor.rms_yaw_error_deg_s > 0 else math.inf
    said = f"RMS yaw-rate error {rms:.3f} deg/s, {ratio:.2f} x the floor {floor.rms_yaw_error_deg_s:.3f} deg/s"
    if factor is None:
        return _skip("tracking", f"{said}; no tracking factor given")
    return _check("tracking", ratio <= factor, ratio, factor, f"{said} (limit {factor:g} x)")


def _delay_bound(metrics: Mapping[str, Any], budget: Mapping[str, Any] | None) -> Check:
    delay = metrics.get("loop_delay_s", {})
    if not delay.get("count"):
        return _skip("loop_delay_bound", "no command took effect: no loop delay measured")
    if budget is None:
        return _skip("loop_delay_bound", "no analytical bound for this bus")
    if budget.get("total_s") is None:
        return _skip("loop_delay_bound", f"bus {budget.get('preset')} is overloaded: the loop delay has no bound")
    if not budget.get("assumes_no_errors", True):
        return _skip("loop_delay_bound", f"bus {budget.get('preset')} injects bit errors: the analysis is no bound")
    worst, bound = delay["max_s"], budget["total_s"]
    return _check("loop_delay_bound", worst <= bound, worst, bound,
                  f"largest loop delay {1e3 * worst:.3f} ms over {delay['count']} commands (bound "
                  f"{1e3 * bound:.3f} ms, the worst case of bus {budget.get('preset')})")
