"""The bounded tap: what the live view reads of a running vehicle ECU, and where its controls act.

One clock event per sensor period (10 ms; every fifth in an unpaced simulation), just after the ECU sampled its
sensors and chassis at that instant,
reads what the ECU already keeps: the plant's outputs, the command in force, its counters (commands, E2E and
SecOC rejections) and the bus monitor's last complete load window; the loop delays are the ECU's own, seen
as it adds them. A row is twelve numbers, packed as bytes (JSON's text of them cost more than the rest of the tap);
rows are handed to the server in batches through the link's
non-blocking pipe (:class:`canhil.view.link.Link`), and the tap holds at most one batch. Nothing runs per frame
or per tick, and nothing at all without ``--view``.

Virtual time. A simulation runs ~40x faster than real time, so "acting on the loop" needs a choice. Here the
run is *paced* to the replay speed the view was asked for (``--view-speed``, default 1: real time): the
emulated time on the page is the emulated time of the loop, a control clicked at t = 4.2 s on the page takes
effect at the next tap event (t = 4.21 s) and is recorded with that time, and pausing the replay pauses the
run. With speed 0 the run goes as fast as it can and the page shows it whole when it is done (controls then
act at whatever emulated time the run has reached). Pacing sleeps between events and never changes what the
loop computes: a paced run's summary is the unpaced run's.
"""

from __future__ import annotations

import math
import time
from array import array
from typing import Any

from canhil.bus.stats import ResponseStats
from canhil.clock import NS_PER_S, Clock, VirtualClock
from canhil.ecu.faults import KINDS as FAULT_KINDS
from canhil.ecu.runner import merge_summaries
from canhil.ecu.vehicle_ecu import VehicleEcu
from canhil.errors import CanhilError, InputError
from canhil.secure.attacks import KINDS as ATTACK_KINDS
from canhil.secure.attacks import AttackSpec
from canhil.vehicle.manoeuvres import yaw_rate_reference
from canhil.view.link import FLUSH_S, PAUSE_POLL_S, SUMMARY_S, Link, pack

UNPACED_ROWS = 5  # an unpaced run (shown whole when done) gets a row every 5th sensor period: 50 ms
ATTACK_SPAN_S = 1e6  # an attack started from the panel runs until stopped (or the run ends)


class _TappedDelays(ResponseStats):
    """The ECU's loop-delay statistics, which also keep the delays added since the tap last looked."""

    __slots__ = ("recent",)

    def __init__(self) -> None:
        super().__init__()
        self.recent: list[int] = []

    def add(self, ticks: int) -> None:
        super().add(ticks)
        self.recent.append(ticks)


class ViewTap:
    """Reads a :class:`VehicleEcu` into the view and applies the view's controls to it.

    ``speed``: the replay speed of a virtual-time run (0: unpaced; ignored on the wall clock); ``extra``: the
    summary keys the command adds to the ECU's (scenario, law, budget), so the summary so far has its keys."""

    def __init__(self, link: Link, *, command: str, speed: float = 1.0, extra: dict[str, Any] | None = None,
                 delay_bound_s: float | None = None) -> None:
        self.link, self.command, self.speed = link, command, speed
        self.extra = dict(extra or {})
        self.delay_bound_s = delay_bound_s
        self.paused = False
        self._rows = array("d")  # the rows since the last batch, flat (see canhil.view.store.ROW)
        self._delays = array("d")  # (t, delay) pairs
        self._saturated = 0
        self._dropped_told = 0
        self._peak_load = 0.0  # of the complete load windows so far (the summary so far does not scan them)

    # -- wiring -------------------------------------------------------------------------------------------
    def attach(self, clock: Clock, veh: VehicleEcu) -> None:
        """Before the ECU starts: tap its loop delays and read it at every sensor period."""
        self.clock, self.veh = clock, veh
        veh.loop_delay = _TappedDelays()
        self.virtual = isinstance(clock, VirtualClock)
        self.paced = self.virtual and self.speed > 0
        self._window_bits = veh.bus.monitor.load.window_bits
        self._bits_floor = veh.timing.bits_floor
        cfg = veh.cfg
        # a row per sensor period while the page follows the run; an unpaced run is seen whole when done, at
        # most 8000 points a plot, and a row per sensor period would cost it ~5 % of its speed for nothing
        period = cfg.sensor_period_ns * (UNPACED_ROWS if self.virtual and not self.paced else 1)
        self.link.send({"meta": {
            "command": self.command, "mode": "virtual-time" if self.virtual else "real-time",
            "speed": self.speed if self.virtual else None, "paced": self.paced,
            "scenario": cfg.scenario.name, "bus": cfg.preset.name, "duration_s": self.extra.get("duration_s"),
            "u_max_n": cfg.u_max, "delay_bound_s": self.delay_bound_s, "sample_s": period / NS_PER_S,
            "controls": {"messages": [veh.contract.sensors.name, veh.contract.chassis.name],
                         "fault_kinds": list(FAULT_KINDS), "attack_kinds": list(ATTACK_KINDS),
                         "pause": self.virtual, "load": veh.bus.restbus is not None},
        }})
        self._origin = time.monotonic()
        self._last_flush = self._last_summary = self._origin
        # priority 5: after the sensor (3) and chassis (4) samples of the same instant, so the plant is current
        clock.every(period, self._sample, offset=0, priority=5)

    # -- every sensor period ------------------------------------------------------------------------------
    def _sample(self) -> None:
        veh, now = self.veh, self.clock.now()
        t = now / NS_PER_S
        plant = veh.plant
        out = plant.outputs()
        steer = veh.cfg.scenario.steer(t)
        saturated = veh.metrics.saturated
        status = 0 if not veh.controlled else (2 if saturated > self._saturated else 1)
        self._saturated = saturated
        window = self._bits_floor(now) // self._window_bits - 1  # the last complete load window
        load = veh.bus.monitor.load.window_load(window) if window >= 0 else math.nan
        if load > self._peak_load:  # every window is read: the sensor period is shorter than a window
            self._peak_load = load
        self._rows.extend((t, out.r, yaw_rate_reference(steer, plant.vx, veh.params), veh.fyf_demand, out.fyf,
                           steer, plant.delta_cmd, out.delta, status, load, sum(veh.metrics.e2e.values()),
                           veh.secoc_rejected))
        recent = veh.loop_delay.recent
        if recent:
            for d in recent:
                self._delays.extend((t, d / NS_PER_S))
            recent.clear()
        wall = time.monotonic()
        if wall - self._last_flush >= FLUSH_S:
            self._flush(wall)
        if self.paced or self.paused:
            self._pace(now)

    def _flush(self, wall: float) -> None:
        msg: dict[str, Any] = {"rows": pack(self._rows), "delays": pack(self._delays)}
        if wall - self._last_summary >= SUMMARY_S:
            msg["summary"] = self.summary_so_far()
            self._last_summary = wall
        if self.link.dropped != self._dropped_told:
            msg["dropped"] = self._dropped_told = self.link.dropped
        self.link.send(msg)
        self._rows, self._delays = array("d"), array("d")
        self._last_flush = wall
        self._apply(self.link.receive())

    def _pace(self, now: int) -> None:
        """Wait until the wall clock reaches this instant of the replay, and while paused."""
        while True:
            wall = time.monotonic()
            if self.paused:
                time.sleep(PAUSE_POLL_S)
                self._origin += time.monotonic() - wall  # a pause moves the replay's origin
                self._flush(time.monotonic())
                continue
            due = self._origin + now / NS_PER_S / self.speed
            if wall >= due or not self.paced:
                return
            time.sleep(min(due - wall, PAUSE_POLL_S))
            self._flush(time.monotonic())

    def summary_so_far(self) -> dict[str, Any]:
        """The run's summary as of now, with the command's keys; the peak bus load is the tap's own (the same
        windows' maximum), since scanning every window costs the loop time in proportion to the run's length."""
        s = merge_summaries(self.veh.summary(windows=False), None)
        s["bus_load"]["peak"] = self._peak_load
        s.update(self.extra)
        s["duration_s"] = self.clock.now() / NS_PER_S
        return s

    # -- controls -----------------------------------------------------------------------------------------
    def _apply(self, controls: list[dict[str, Any]]) -> None:
        for msg in controls:
            do = msg.get("do")
            before = len(self.veh.actions)
            try:
                self._control(do, msg)
            except (CanhilError, KeyError, TypeError, ValueError) as exc:
                self.link.send({"error": f"{do}: {exc}"})
                continue
            for action in self.veh.actions[before:]:
                self.link.send({"action": action, "paused": self.paused})

    def _control(self, do: Any, msg: dict[str, Any]) -> None:
        veh, on = self.veh, bool(msg.get("on", True))
        if do == "fault":
            (veh.start_fault if on else veh.stop_fault)(str(msg["message"]), str(msg["kind"]))
        elif do == "attack":
            kind = str(msg["kind"])
            if not on:
                veh.stop_attack(kind)
                return
            t = self.clock.now() / NS_PER_S
            end = self.extra.get("duration_s") or 0.0  # until the run ends (or it is stopped)
            end = end if end > t else t + ATTACK_SPAN_S
            options = str(msg.get("options") or "")
            veh.start_attack(AttackSpec.parse(f"{kind}:{t:.9f}-{end:.9f}" + (f":{options}" if options else "")))
        elif do == "load":
            veh.scale_restbus(float(msg["scale"]))
        elif do == "pause":
            if not self.virtual:
                raise InputError("a real-time run cannot pause (the controller would time out): only a "
                                 "virtual-time run or a replayed log can")
            if on != self.paused:
                self.paused = on
                veh.note("pause" if on else "resume", "replay")
        else:
            raise InputError("unknown control")

    # -- end of run ---------------------------------------------------------------------------------------
    def finish(self, summary: dict[str, Any], *, final: bool = True) -> None:
        """The run is over: the rows left, then the command's own summary (what it printed); ``final=False``
        when another process has the last word (``canhil run`` merges the two ECUs' summaries)."""
        self.link.send({"rows": pack(self._rows), "delays": pack(self._delays), "dropped": self.link.dropped,
                        "paused": False})
        self._rows, self._delays = array("d"), array("d")
        if final:
            self.link.final(summary)
        else:
            self.link.send({"summary": summary})
            self.link.drain()
