"""What one run is judged by, computed from its 1 ms time series, its summary and its trace.

The oscillation measure is :func:`canhil.control.measures.fyf_oscillation` (the trace review computes the
same one from a log), on the run's 1 ms series of Fyf and of the driver's request δ_sw.

Time at saturation: the time during which the applied force demand sat at ±u_max (the controller's clamp).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from canhil.codec.messages import Contract, CtrlStatus
from canhil.control.measures import fyf_oscillation
from canhil.errors import FileAccessError, ParseError
from canhil.trace.loop_delay import LoopDelay, NewestSample, sample_instant
from canhil.trace.reader import LogReader


def time_at_saturation(t: np.ndarray, demand: np.ndarray, u_max: float, resolution: float) -> float:
    """Seconds during which |applied demand| ≥ u_max − resolution/2 (the demand travels quantised on CAN)."""
    if t.size < 2:
        return 0.0
    dt = float(np.median(np.diff(t)))
    return float(np.count_nonzero(np.abs(demand) >= u_max - resolution / 2) * dt)


def loop_delays_from_trace(path: Path, contract: Contract, *, command_timeout_s: float) -> np.ndarray:
    """Every loop delay (s) the trace shows: command end of frame minus the sampling instant it echoes.

    The trace stamps each frame at its end of frame. A command counts as the vehicle ECU counts it: its E2E
    check passes (same receiver) and its status is applied (ACTIVE or SATURATED); it is matched to the sensor
    frame it echoes by :class:`~canhil.trace.loop_delay.LoopDelay`, the routine the ECU uses. Sampling
    instants are recovered from the sensor frames' timestamps (exact when sampling happens on whole
    milliseconds, as the DBC's periods do); timestamps have microsecond resolution. The trace is the run's own:
    a line that cannot be read is an error, not something to skip.

    On a network whose command has no echo, a command is matched to the newest sensor frame that ended before
    it did (:class:`~canhil.trace.loop_delay.NewestSample`; the trace does not show when it was sent), sampled
    at its sample time or, without one, at the start of its sensor period.
    """
    sensors, command = contract.sensors, contract.command
    rx = command.receiver(timeout_ns=round(command_timeout_s * 1e9))
    wrap_ms = contract.sample_time_wrap_ms
    matcher: LoopDelay[float] = LoopDelay(wrap_ms / 1000)
    newest: NewestSample[float] = NewestSample()
    echo, sampled = contract.echo, "SampleTime" in sensors.by_name
    grid_s = (sensors.cycle_time_ms or 10) / 1000
    delays = []
    reader = LogReader(path)
    try:
        for frame in reader:
            if frame.error or frame.remote:
                continue
            if frame.can_id == sensors.frame_id and frame.extended == sensors.extended:
                if sensors.verify(frame.data) is None:
                    st = int(sensors.decode(frame.data, check=False)["SampleTime"])
                    if echo:
                        matcher.sensor(st, sample_instant(frame.timestamp, st, wrap_ms))
                    else:
                        t = frame.timestamp
                        newest.sensor(sample_instant(t, st, wrap_ms) if sampled else
                                      math.floor(t / grid_s + 1e-9) * grid_s, t)
                continue
            if frame.can_id != command.frame_id or frame.extended != command.extended:
                continue
            rx.check(frame.data, round(frame.timestamp * 1e9))
            if not rx.valid:
                continue
            values = command.decode(frame.data, check=False)
            status = CtrlStatus.of(values["CtrlStatus"])
            if status is not None and status.applied:
                delay = matcher.command(int(values["EchoSampleTime"]), frame.timestamp) if echo else \
                    newest.command(frame.timestamp, frame.timestamp)
                if delay is not None:
                    delays.append(delay)
    except OSError as exc:
        raise FileAccessError(f"cannot read trace {path}: {exc.strerror or exc}") from None
    if reader.report.bad or reader.report.truncated:
        raise ParseError("; ".join(reader.report.problems()))  # each problem names the file and line
    return np.asarray(delays, dtype=float)


def demand_resolution(contract: Contract) -> float | None:
    """The step of the command's force demand (N), None on a network whose command carries none."""
    demand = contract.command.by_name.get("FyfDemand")
    return None if demand is None else demand.scale


def run_measures(series: dict[str, np.ndarray], summary: dict[str, Any], *,
                 resolution_n: float | None) -> dict[str, Any]:
    """The numbers of one run that results.md and metrics.json report (names as in the run summary);
    ``resolution_n``: :func:`demand_resolution` (None: no time at saturation can be told)."""
    t, u_max = series["t"], float(summary["u_max_n"])
    osc = fyf_oscillation(t, series["fyf"], series["steer_request"])
    delay = summary.get("loop_delay_s", {})
    return {
        "rms_yaw_error_deg_s": summary["rms_yaw_error_deg_s"],
        "peak_yaw_error_deg_s": summary["peak_yaw_error_deg_s"],
        "peak_yaw_ref_deg_s": float(np.max(np.abs(series["r_ref"]))) * 180.0 / math.pi if t.size else 0.0,
        "max_abs_vy_m_s": summary["max_abs_vy_m_s"],
        "max_abs_ay_m_s2": summary["max_abs_ay_m_s2"],
        "max_abs_fyf_n": summary["max_abs_fyf_n"],
        "max_abs_fyf_demand_n": summary["max_abs_fyf_demand_n"],
        "u_max_n": u_max,
        "time_at_saturation_s": None if resolution_n is None else
        time_at_saturation(t, series["fyf_demand"], u_max, resolution_n),
        "fyf_hf_rms_n": osc.rms_n,
        "fyf_hf_peak_hz": osc.peak_hz,
        "hf_window_s": list(osc.window_s) if osc.window_s else None,
        "loop_delay_s": {k: delay.get(k) for k in ("count", "min_s", "median_s", "p99_s", "max_s", "mean_s")},
    }
