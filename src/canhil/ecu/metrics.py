"""What a run measures, in memory that does not grow with the run's length.

The summary's field names are the public contract of every run's JSON (``canhil sim``, ``canhil run``, the
vehicle ECU): ``rms_yaw_error_deg_s``, ``max_abs_fyf_n``, ``saturated_fraction``, ``loop_delay_s``, ``frames``,
``e2e_errors``, ``fallback_events``.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from canhil.vehicle.plant import PlantOutputs, TrackingStats

# The kind counted for an intact, new frame that a receiver did not use because earlier errors left its E2E
# state machine INVALID (the E2E statuses name the others: WRONG_CRC, WRONG_LENGTH, REPEATED, WRONG_SEQUENCE,
# OK_SOME_LOST)
INVALID_STATE = "INVALID_STATE"


class RunMetrics:
    """Streaming accumulators over the 1 ms plant grid, the frames on the bus and the received commands."""

    def __init__(self, u_max: float | None, resolution: float, *, demand: bool = True, status: bool = True) -> None:
        """``demand``/``status``: the commands carry the front-force demand / the controller's state (a network
        map may have neither: the summary then says null for what it cannot know)."""
        self.u_max = u_max  # the limit of the controller the vehicle runs with (None: not known)
        self._demand, self._status = demand, status
        self._over_limit_at = None if u_max is None else u_max + resolution / 2  # FyfDemand travels quantised
        self._over_limit = 0
        self.tracking = TrackingStats()  # the 1 ms grid: yaw-rate error (deg/s) and peaks, compiled
        self._commands = 0
        self._saturated = 0
        self._max_demand = 0.0
        self.e2e: Counter[tuple[str, str]] = Counter()
        self.fallbacks = 0  # the vehicle went back to the driver's steering

    @property
    def commands(self) -> int:
        """Commands applied so far."""
        return self._commands

    @property
    def saturated(self) -> int:
        """Of those, commands that said SATURATED."""
        return self._saturated

    def sample(self, out: PlantOutputs, r_ref: float) -> None:
        """One point of the grid (the vehicle ECU adds its own with :meth:`Plant.advance_and_sample`)."""
        self.tracking.add(out.r, out.vy, out.ay, out.fyf, r_ref)

    def command(self, fyf_demand: float | None, saturated: bool) -> None:
        self._commands += 1
        self._saturated += bool(saturated)
        if fyf_demand is None:  # a network whose command carries no force demand
            return
        self._max_demand = max(self._max_demand, abs(fyf_demand))
        if self._over_limit_at is not None and abs(fyf_demand) > self._over_limit_at:
            self._over_limit += 1

    def e2e_error(self, message: str, kind: str) -> None:
        self.e2e[(message, kind)] += 1

    def fallback_event(self) -> None:
        self.fallbacks += 1

    def summary(self, bus: dict[str, Any]) -> dict[str, Any]:
        """Everything measured, with the bus figures at the end of the run (:func:`bus_figures` of the emulated
        bus, or the wire's own: ``frames``, ``lost_frames``, ``response_s``, ``frames_per_s``, ``bus_load``,
        ``error_frames``)."""
        errors: dict[str, dict[str, int]] = {}
        for (msg, kind), n in sorted(self.e2e.items()):
            errors.setdefault(msg, {})[kind] = n
        grid = self.tracking
        return {
            "rms_yaw_error_deg_s": math.sqrt(grid.sq_err / grid.n) if grid.n else 0.0,
            "peak_yaw_error_deg_s": grid.peak_err,
            "max_abs_vy_m_s": grid.peak_vy,
            "max_abs_ay_m_s2": grid.peak_ay,
            "max_abs_fyf_n": grid.peak_fyf,
            "max_abs_fyf_demand_n": self._max_demand if self._demand else None,
            "u_max_n": self.u_max,
            "commands_applied": self._commands,
            "commands_over_limit": None if self.u_max is None else self._over_limit,
            "saturated_fraction": (self._saturated / self._commands if self._commands else 0.0)
            if self._status else None,
            **bus,
            "e2e_errors": errors,
            "fallback_events": {"vehicle": self.fallbacks},
        }



def bus_figures(bus: dict[str, Any]) -> dict[str, Any]:
    """The run summary's figures of an emulated bus, from :meth:`BusSession.summary`."""
    load = {k: bus["bus_load"][k] for k in ("window_s", "mean", "peak")}  # not every window of a long run
    messages = sorted(bus["messages"], key=lambda m: m["name"])
    return {
        "frames": {m["name"]: m["count"] for m in messages},
        "lost_frames": {m["name"]: m["lost"] for m in messages if m["lost"]},
        "response_s": {m["name"]: {k: m[k] for k in ("count", "min_s", "mean_s", "p99_s", "max_s")}
                       for m in messages},
        "frames_per_s": bus["frames_per_s"],
        "bus_load": load,
        "error_frames": bus["error_frames"],
    }

