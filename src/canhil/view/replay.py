"""``canhil trace view``: a recorded log played through the live view, as a run would have shown it.

The log's frames go, in order, to the trace review (:class:`canhil.trace.review.Reviewer`), whose result so far
is the summary, and are read into the same rows as a vehicle ECU's tap makes (:mod:`canhil.view.tap`): one
per ``VDM_Sensors`` frame, with the latest chassis and command values; r_d from the sensors' steering request
and speed as the vehicle ECU computes it; the loop delays by the one loop-delay routine of the trace package.
The log is played at the chosen speed by its own timestamps (0: as fast as it reads); the only control is
pause, since a recorded loop cannot be changed.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Iterable
from typing import Any

from canhil.bus.candump import LogFrame
from canhil.codec.messages import CtrlStatus
from canhil.errors import CanhilError, InputError
from canhil.trace.loop_delay import LoopDelay, sample_instant
from canhil.trace.review import EPOCH_THRESHOLD_S, Reviewer
from canhil.vehicle.manoeuvres import yaw_rate_reference
from canhil.vehicle.params import VehicleParams
from canhil.view.link import FLUSH_S, PAUSE_POLL_S, SUMMARY_S, Link, pack

_STATUS = {CtrlStatus.ACTIVE.value: 1, CtrlStatus.SATURATED.value: 2}  # else: the driver steers


class LogReplay:
    """Feeds one log's frames to a reviewer and the view; :meth:`play`, then :meth:`finish`."""

    def __init__(self, reviewer: Reviewer, link: Link, *, speed: float, meta: dict[str, Any],
                 params: VehicleParams | None = None) -> None:
        contract = reviewer.contract
        if contract is None:
            raise InputError(f"the log view needs the loop's messages in the DBC: {reviewer.contract_problem}")
        self.reviewer, self.link, self.speed = reviewer, link, speed
        self.params = params if params is not None else VehicleParams()
        self._sensors, self._chassis, self._command = contract.sensors, contract.chassis, contract.command
        self._wrap_ms = contract.sample_time_wrap_ms
        self._loop: LoopDelay[float] = LoopDelay(self._wrap_ms / 1000)
        self._offset: float | None = None  # log clock minus ECU clock, for logs with absolute times
        self._t0: float | None = None
        self._rows = array("d")  # as the tap's (NaN: not known yet)
        self._delays = array("d")
        self._now = 0.0  # the replay's time: of the last sensor frame
        nan = math.nan
        self._latest = {"fyf": nan, "steer_actual": nan, "fyf_demand": nan, "steer_cmd": nan, "status": 0}
        self.paused = False
        self.actions: list[dict[str, Any]] = []
        link.send({"meta": {**meta, "command": "trace view", "mode": "replay", "speed": speed, "paced": speed > 0,
                            "controls": {"messages": [], "fault_kinds": [], "attack_kinds": [], "pause": True,
                                         "load": False}}})
        self._origin = time.monotonic()
        self._last_flush = self._last_summary = self._origin
        self._summary_cost = 0.0

    def play(self, chunks: Iterable[list[LogFrame]]) -> None:
        for frames in chunks:
            for frame in frames:
                self.reviewer.add(frame)
                self._frame(frame)

    # -- one frame ----------------------------------------------------------------------------------------
    def _frame(self, frame: LogFrame) -> None:
        if frame.error or frame.remote:
            return
        if self.reviewer.channel is not None and frame.channel != self.reviewer.channel:
            return
        key = (frame.can_id, frame.extended)
        for codec, take in ((self._sensors, self._sensor), (self._chassis, self._chassis_values),
                            (self._command, self._command_values)):
            if key == (codec.frame_id, codec.extended):
                try:
                    values = codec.decode(frame.data[: codec.length], check=False)
                except CanhilError:  # a short frame: the review counts it
                    return
                take(frame.timestamp, values)
                return

    def _chassis_values(self, t: float, v: dict[str, float]) -> None:
        self._latest.update(fyf=v["FyfActual"], steer_actual=v["SteerAngleActual"])

    def _command_values(self, t: float, v: dict[str, float]) -> None:
        status = _STATUS.get(int(v["CtrlStatus"]), 0)
        self._latest.update(fyf_demand=v["FyfDemand"], steer_cmd=v["SteerAngleCmd"], status=status)
        if status:
            delay = self._loop.command(int(v["EchoSampleTime"]), t)
            if delay is not None:
                self._delays.extend((self._time(t), delay))

    def _sensor(self, t: float, v: dict[str, float]) -> None:
        st = int(v["SampleTime"])
        if t > EPOCH_THRESHOLD_S:  # absolute times: the ECU clock's offset, as the review estimates it
            offset = t - ((t * 1000 - st) % self._wrap_ms) / 1000
            self._offset = offset if self._offset is None else min(self._offset, offset)
        self._loop.sensor(st, sample_instant(t, st, self._wrap_ms, self._offset or 0.0))
        steer, vx = v["SteerWheelReq"], v["VehSpeed"]
        latest = self._latest
        self._now = self._time(t)
        self._rows.extend((self._now, v["YawRate"], yaw_rate_reference(steer, vx, self.params),
                           latest["fyf_demand"], latest["fyf"], steer, latest["steer_cmd"], latest["steer_actual"],
                           latest["status"], self._load(t), self._rejected(), 0))
        self._pace(t)

    def _time(self, t: float) -> float:
        if self._t0 is None:
            self._t0 = t
        return t - self._t0

    def _load(self, t: float) -> float:
        load = self.reviewer.load
        if load is None:
            return math.nan
        index = int(round(t * load.ticks_per_s) // load.window_ticks) - 1  # the last complete window
        return load.window_load(index) if index >= 0 else math.nan

    def _rejected(self) -> int:
        return sum(n for m in self.reviewer.stats.values() for status, n in m.e2e.items() if not status.usable)

    # -- pacing, pause, batches ---------------------------------------------------------------------------
    def _pace(self, t: float) -> None:
        wall = time.monotonic()
        if wall - self._last_flush >= FLUSH_S:
            self._flush(wall)
        while True:
            wall = time.monotonic()
            if self.paused:
                time.sleep(PAUSE_POLL_S)
                self._origin += time.monotonic() - wall
                self._flush(time.monotonic())
                continue
            due = self._origin + self._time(t) / self.speed if self.speed > 0 else wall
            if wall >= due:
                return
            time.sleep(min(due - wall, PAUSE_POLL_S))
            self._flush(time.monotonic())

    def _flush(self, wall: float) -> None:
        msg: dict[str, Any] = {"rows": pack(self._rows), "delays": pack(self._delays)}
        if wall - self._last_summary >= max(SUMMARY_S, 10 * self._summary_cost):  # a long log's review costs
            msg["summary"] = self.summary_so_far()
            self._summary_cost = time.monotonic() - wall
            self._last_summary = time.monotonic()
        self.link.send(msg)
        self._rows, self._delays = array("d"), array("d")
        self._last_flush = wall
        for control in self.link.receive():
            self._control(control)

    def _control(self, msg: dict[str, Any]) -> None:
        if msg.get("do") != "pause":
            self.link.send({"error": f"{msg.get('do')}: a recorded log cannot be changed, only paused"})
            return
        on = bool(msg.get("on", True))
        if on != self.paused:
            self.paused = on
            action = {"t_s": self._now, "action": "pause" if on else "resume", "what": "replay"}
            self.actions.append(action)
            self.link.send({"action": action, "paused": on})

    def summary_so_far(self) -> dict[str, Any]:
        return self.reviewer.result()

    def finish(self, result: dict[str, Any]) -> None:
        """The log is read: the rows left, then the review's own result (what ``trace review --json`` says)."""
        self.link.send({"rows": pack(self._rows), "delays": pack(self._delays), "paused": False})
        self._rows, self._delays = array("d"), array("d")
        self.link.final(result)
