"""Trace review: what a log says about timing, integrity and the control loop.

One pass over the log keeps per-message running statistics (count, period, gaps, E2E failures), the bus load
per window, and compact arrays of the control frames; the loop delay, saturation and controller-state episodes
are computed from those arrays at the end. Memory grows only with the control frames (~300 per second of log).

Loop delay. The vehicle ECU samples at instants t_s (whole milliseconds on its clock) and sends VDM_Sensors
with ``SampleTime`` = t_s in ms modulo the wrap (256 ms); the controller echoes it in
``LCC_Command.EchoSampleTime``. The delay of a command is its frame's timestamp (end of frame) minus the t_s
of the latest sensor frame, at or before the command, with that ``SampleTime``. t_s is the start of the latest
millisecond at or before the sensor frame's timestamp whose value modulo the wrap is ``SampleTime``
(unambiguous while delays stay below the wrap).
When the log's timestamps are absolute (epoch) times, the log clock and the ECU clock differ by an unknown
offset; it is estimated as the smallest observed (sensor frame time − its sample time) modulo the wrap, minus
the frame's own transmission time when the bit rate is known (exact when any sensor frame found the bus idle).

On a network whose command echoes no sample (a network map without ``echo``), a command's delay is counted from
the newest sensor frame delivered before the command was sent (:class:`~canhil.trace.loop_delay.NewestSample`, as
the vehicle ECU counts it). A log shows when a command frame began (its end minus its length, when the bit rate is
known), not when the controller sent it: a periodic controller sends at instants of its period's grid, whose phase
is estimated as the earliest start of a command frame modulo the period (exact when one found the bus idle, as
the clock offset above), and each command is taken as sent at the last grid instant before it began. Without a
sample time on the wire the sampling instant is taken on the sensor period's grid of the log's clock (where
canhil's vehicle ECU samples), or, for epoch timestamps, is the sensor frame's end (the delay then lacks the sensor
frame's own response time); the result's notes say which.

The figures of the delays (median, p99) are those the vehicle ECU reports for its run
(:func:`~canhil.trace.loop_delay.delay_figures`).

Oscillation. The measure is :func:`canhil.control.measures.fyf_oscillation`, the one of the paper's runs: Fyf
is ``VDM_Chassis.FyfActual`` and δ_sw is ``VDM_Sensors.SteerWheelReq``. VDM_Chassis carries no sampling instant:
the vehicle ECU samples it at the instant it samples VDM_Sensors and queues it after it, so each chassis frame
is placed at the sampling instant of the latest sensor frame before it, with that frame's δ_sw; the samples are
put on a uniform grid of their median spacing (10 ms: a lost frame is interpolated over). Against the paper's
measure on the 1 ms series of the same run the RMS agrees within 5 % + 1 N.

The verdict (with a controller file) is a table of named checks, each with its value, its limit and whether it
passed, failed or was skipped (and why): see :func:`verdict_checks`. Only authentic frames count: with a key
file, the frames of a keyed message that do not verify are security findings (``intrusion``), not the
controller's commands.
"""

from __future__ import annotations

import heapq
import itertools
import math
from array import array
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TYPE_CHECKING, Any, NamedTuple

from canhil.bus.candump import LogFrame
from canhil.bus.canfd import DEFAULT_DATA_BITRATE, FdFrame, phase_bits
from canhil.bus.frame import ERROR_DELIMITER_BITS, ERROR_FLAG_BITS, INTERMISSION_BITS, frame_length
from canhil.bus.stats import MIN_LOAD_WINDOW_S
from canhil.bus.units import BitTiming, bit_time, exact
from canhil.codec.e2e import E2EReceiver, E2EStatus
from canhil.codec.messages import Contract, CtrlStatus, MessageCodec, build_codecs
from canhil.codec.roles import RoleMap, load_map
from canhil.control.measures import MIN_SAMPLES, fyf_oscillation, oscillation_limit
from canhil.errors import InputError, ParseError, SecOCError
from canhil.trace.ids import IntrusionDetector
from canhil.trace.loop_delay import LoopDelay, NewestSample, delay_figures, sample_instant

if TYPE_CHECKING:
    from cantools.database import Database

EPOCH_THRESHOLD_S = 1e8  # timestamps above this (1973) are wall-clock epoch times, not an ECU's own clock
GAP_FACTOR = 1.5
TIMEOUT_CYCLES = 3
ERROR_FRAME_BITS = ERROR_FLAG_BITS + ERROR_DELIMITER_BITS + INTERMISSION_BITS  # a lower bound (see BusLoad)
MAX_LISTED_WINDOWS = 100_000  # windows with traffic listed in the result (all are counted)
MAX_EPISODES = 200
HISTOGRAM_BINS = 20
NS = 1_000_000_000
VEHICLE_COMMAND_TIMEOUT_S = 0.05  # canhil's vehicle ECU falls back after this long without a command (its default)
SATURATION_AFTER_STEERING = 0.05  # at most 5 % of the commands at ±u_max once the steering has ended
LOOP_CLOSED_FRACTION = 0.9  # the controller steers at least 90 % of the time (as the HIL verdict asks of a run)


@dataclass
class MessageStats:
    """Running statistics of one message (constant memory)."""

    name: str
    frame_id: int
    extended: bool
    cycle_s: float | None
    count: int = 0
    _last: float | None = None
    _sum: float = 0.0
    _sum_sq: float = 0.0
    min_period: float = math.inf
    max_period: float = 0.0
    gaps: int = 0
    gap_episodes: list[tuple[float, float]] = field(default_factory=list)
    e2e: dict[E2EStatus, int] = field(default_factory=dict)  # first failure of a kind first, as listed
    secoc_unused: int = 0  # frames SecOC did not pass (rejected, or before it synchronised): not counted above

    def __post_init__(self) -> None:
        self._gap_s = GAP_FACTOR * self.cycle_s if self.cycle_s else math.inf  # a longer period is a gap

    def add(self, t: float) -> None:
        self.count += 1
        last = self._last
        self._last = t
        if last is None:
            return
        period = t - last
        self._sum += period
        self._sum_sq += period * period
        if period < self.min_period:
            self.min_period = period
        if period > self.max_period:
            self.max_period = period
        if period > self._gap_s:
            self.gaps += 1
            if len(self.gap_episodes) < MAX_EPISODES:
                self.gap_episodes.append((last, t))

    def failed(self, status: E2EStatus) -> None:
        """A frame failed a check (a plain dict: a Counter's += costs twice as much, on every bad frame)."""
        self.e2e[status] = self.e2e.get(status, 0) + 1

    def to_dict(self) -> dict[str, Any]:
        n = self.count - 1
        mean = self._sum / n if n > 0 else None
        std = math.sqrt(max(self._sum_sq / n - mean * mean, 0.0)) if mean is not None else None
        return {
            "name": self.name, "frame_id": self.frame_id, "extended": self.extended,
            "cycle_ms": None if self.cycle_s is None else round(self.cycle_s * 1000, 6), "count": self.count,
            "period_mean_s": mean, "period_jitter_s": std,
            "period_min_s": self.min_period if n > 0 else None, "period_max_s": self.max_period if n > 0 else None,
            "gaps": self.gaps if self.cycle_s else None,
            "gap_episodes": [{"start": a, "end": b} for a, b in self.gap_episodes],
            "e2e": {status.name: n for status, n in self.e2e.items()}, "secoc_unused": self.secoc_unused,
        }


class BusLoad:
    """Busy time per time window, from each frame's exact length ending at its timestamp.

    Time is counted in ticks that divide both bit times, the arbitration bit rate's and the CAN FD data bit
    rate's (``lcm`` of the two rates per second), so a CAN FD frame counts exactly: its arbitration-phase bits
    at ``bitrate``, its data-phase bits at ``data_bitrate`` when it switches (BRS), as
    :func:`~canhil.bus.canfd.phase_bits` counts them. Frames are serialised: one bus carries one frame at a
    time, so a frame whose timestamp would make it start before the previous one ended (a log's timestamps are
    coarser than a frame) is moved to start then; no window reads above 100 %. The peak is over windows the log
    covers completely (none in a log shorter than one window: then there is no peak), the mean is all busy time
    over the log's span, from its first frame's start to its last frame's end (none for a single frame, whose
    span is itself). Error frames count their flag,
    delimiter and intermission (the log does not show how much of the destroyed frame was sent before, so
    error-heavy windows are underestimated).

    The work and memory follow the frames, not the windows: a window a frame only partly fills has an entry
    (busy ticks by window index), and the windows a frame covers completely (a frame longer than a window) are
    kept as one run of indices, which the result expands only as far as it lists windows. (The same sums as a
    :class:`~canhil.bus.stats.LoadMeter` would keep, without its entry per covered window.)
    """

    def __init__(self, bitrate: int, window_s: float, data_bitrate: int = DEFAULT_DATA_BITRATE) -> None:
        if bitrate <= 0 or data_bitrate <= 0:
            raise InputError(f"bit rates must be positive, got {bitrate} and {data_bitrate}")
        BitTiming(bitrate)  # the bit rate's checks
        window = exact(window_s, "load window")
        if window < MIN_LOAD_WINDOW_S:
            raise InputError(f"load window must be at least 1 µs, got {window_s}")
        self.ticks_per_s = math.lcm(bitrate, data_bitrate)
        self.tick_bits = self.ticks_per_s // bitrate  # ticks per arbitration bit
        self.data_tick_bits = self.ticks_per_s // data_bitrate  # ticks per data-phase bit
        self.window_ticks = bit_time(window * self.ticks_per_s)  # an int when whole: Fraction arithmetic is slow
        self.bitrate = bitrate
        self.data_bitrate = data_bitrate
        self.window_s = window_s
        self.fd_frames = 0
        self.begin: int | None = None  # ticks
        self._first_end: int | float = -math.inf  # the first frame's end: a log whose end it is has one frame
        self.end: int | float = -math.inf  # ticks (after the first frame)
        self._windows: dict[int, Any] = {}  # window index -> busy ticks, for windows frames fill partly
        self._runs: list[tuple[int, int]] = []  # windows first..stop-1 completely busy
        # the window the last frame ended in (its end, its index) and its busy ticks so far (not yet in _windows)
        self._high, self._index, self._current = -math.inf, 0, 0

    def add_bits(self, end_s: float, bits: int) -> None:
        """A classical (or error) frame of ``bits`` arbitration bits ended at ``end_s``."""
        self.add(end_s, bits * self.tick_bits)

    def add_fd(self, end_s: float, frame: FdFrame) -> None:
        nominal, data = phase_bits(frame)
        self.fd_frames += 1
        self.add(end_s, nominal * self.tick_bits + data * self.data_tick_bits)

    def add(self, end_s: float, ticks: int) -> None:
        end = round(end_s * self.ticks_per_s)
        start = end - ticks
        if start < self.end:
            start, end = self.end, self.end + ticks
        self.end = end
        if end <= self._high:  # in the window the last frame ended in (the usual case; start is after it)
            self._current += ticks
            return
        if self.begin is None:
            self.begin, self._first_end = start, end
        self._flush()
        w, windows = self.window_ticks, self._windows
        i = int(start // w)
        boundary = (i + 1) * w
        if end > boundary:  # the frame goes on into later windows
            windows[i] = windows.get(i, 0) + (boundary - start)
            last = int(end // w)  # the window the frame ends in
            if last > i + 1:
                self._runs.append((i + 1, last))
            i, start = last, last * w
        self._high, self._index, self._current = (i + 1) * w, i, end - start

    def window_load(self, index: int) -> float:
        """Load (0..1) of window ``index`` once a later frame has ended (a live replay's reading)."""
        busy = self._windows.get(index, 0) + (self._current if index == self._index else 0)
        if self._runs and self._runs[-1][0] <= index < self._runs[-1][1]:
            busy = self.window_ticks
        return float(busy / self.window_ticks)

    def _flush(self) -> None:
        """The busy ticks of the last frame's window into the table of windows."""
        if self._current:
            self._windows[self._index] = self._windows.get(self._index, 0) + self._current
            self._current = 0

    def busy_windows(self) -> Iterator[tuple[int, Any]]:
        """(window index, busy ticks) of the windows that saw traffic, in time order."""
        self._flush()
        w = self.window_ticks
        full = ((i, w) for first, stop in self._runs for i in range(first, stop))
        return heapq.merge(sorted(self._windows.items()), full)

    def busy_window_count(self) -> int:
        self._flush()
        return len(self._windows) + sum(stop - first for first, stop in self._runs)

    @property
    def busy(self) -> Any:
        """All busy ticks."""
        self._flush()
        return sum(self._windows.values()) + self.window_ticks * sum(stop - first for first, stop in self._runs)

    def mean(self) -> Fraction:
        assert self.begin is not None
        return Fraction(self.busy) / (self.end - self.begin) if self.end > self.begin else Fraction(0)

    def peak_window(self) -> tuple[Fraction, int | None]:
        """(load, window index) of the busiest window lying completely in the log's time (the latest of
        equally busy ones); when no window does (a log shorter than a window), the mean and None."""
        assert self.begin is not None
        self._flush()
        w = self.window_ticks
        first, stop = math.ceil(self.begin / w), math.floor(self.end / w)  # windows first .. stop-1 are covered
        if stop <= first:
            return self.mean(), None
        busy, index = max(((b, i) for i, b in self._windows.items() if first <= i < stop), default=(0, first))
        for a, b in self._runs:  # completely busy windows: the latest covered one of each run
            last = min(b, stop) - 1
            if last >= max(a, first):
                busy, index = max((busy, index), (w, last))
        return Fraction(busy) / w, index

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"bitrate": self.bitrate, "data_bitrate": self.data_bitrate,
                               "window_s": self.window_s, "span_s": None, "mean": None, "peak": None,
                               "peak_window_start_s": None, "windows": [], "windows_listed": 0,
                               "fd_frames": self.fd_frames}
        if self.begin is None:
            return out
        w, per_s = self.window_ticks, self.ticks_per_s
        windows = []
        for i, ticks in itertools.islice(self.busy_windows(), MAX_LISTED_WINDOWS):
            covered = min((i + 1) * w, self.end) - max(i * w, self.begin)  # the part of it the log covers
            windows.append({"start_s": float(i * w / per_s), "covered_s": float(covered / per_s),
                            "bits": float(ticks / self.tick_bits), "load": float(ticks / covered)})
        peak, index = self.peak_window()
        return out | {"span_s": float((self.end - self.begin) / per_s),
                      "mean": float(self.mean()) if self.end > self._first_end else None,
                      "peak": None if index is None else float(peak),  # no window lies in the log: no peak
                      "peak_window_start_s": None if index is None else float(index * w / per_s),
                      "windows": windows, "windows_listed": len(windows), "busy_windows": self.busy_window_count()}


_SENSOR, _COMMAND, _CHASSIS = "sensor", "command", "chassis"  # the contract's roles of messages in the loop review


@dataclass
class ControlFrames:
    """The usable control frames, as compact arrays (time order as in the log)."""

    sensor_t: array = field(default_factory=lambda: array("d"))
    sensor_st: array = field(default_factory=lambda: array("l"))
    sensor_tx_s: array = field(default_factory=lambda: array("d"))  # own transmission time, 0 if unknown
    sensor_steer: array = field(default_factory=lambda: array("d"))  # SteerWheelReq: the driver's request δ_sw
    chassis_t: array = field(default_factory=lambda: array("d"))
    chassis_fyf: array = field(default_factory=lambda: array("d"))  # FyfActual
    cmd_t: array = field(default_factory=lambda: array("d"))
    cmd_tx_s: array = field(default_factory=lambda: array("d"))  # own transmission time, 0 if unknown
    cmd_echo: array = field(default_factory=lambda: array("l"))
    cmd_fyf: array = field(default_factory=lambda: array("d"))
    cmd_status: array = field(default_factory=lambda: array("l"))


@dataclass
class Limits:
    """What the controller was designed for (from its file); None where unknown."""

    tau_max_s: float | None = None
    u_max: float | None = None


class Reviewer:
    """Feed frames with :meth:`add`, then :meth:`result`."""

    def __init__(self, db: Database, *, bitrate: int | None = None, data_bitrate: int = DEFAULT_DATA_BITRATE,
                 window_s: float = 1.0, channel: str | None = None, limits: Limits | None = None,
                 dbc_path: object = None, keys: dict[str, Any] | None = None, keys_path: object = None,
                 roles: RoleMap | None = None) -> None:
        """``roles``: the network map the log's loop ran on (None: the packaged one, on ``dbc_path``); its
        control messages are reviewed by their roles."""
        try:
            roles = roles if roles is not None else load_map(dbc=dbc_path)
            self.contract: Contract | None = Contract.from_map(db, roles)
            self.contract_problem = ""
        except ParseError as exc:
            self.contract, self.contract_problem = None, str(exc)
        self.codecs: dict[tuple[int, bool], MessageCodec] = build_codecs(db)
        if self.contract is not None:  # the control messages by their roles, protected as the map says
            self.codecs.update({_key(c): c for c in self.contract.codecs})
        self._echo = self.contract is None or self.contract.echo
        self.keys_path = keys_path
        self.stats = {key: MessageStats(c.name, c.frame_id, c.extended,
                                        c.cycle_time_ms / 1000 if c.cycle_time_ms else None)
                      for key, c in self.codecs.items()}
        self.receivers = {key: c.receiver(timeout_ns=TIMEOUT_CYCLES * c.cycle_time_ms * 1_000_000)
                          for key, c in self.codecs.items() if c.data_id is not None and c.cycle_time_ms}
        self._last_usable: dict[E2EReceiver, float] = {}  # by receiver: no key tuple to make per frame
        self.load = BusLoad(bitrate, window_s, data_bitrate) if bitrate is not None else None
        self.bitrate = bitrate
        self.channel = channel
        self.limits = limits or Limits()
        self.channels: dict[str, int] = {}  # frames per channel (a Counter's += costs twice a dict's get)
        self.known = 0
        self.unknown = 0
        self.error_frames = 0
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.control = ControlFrames()
        self.key_notes = self._check_keys(keys) if keys is not None else []
        self.ids = IntrusionDetector(self.codecs, keys, bitrate=bitrate, data_bitrate=data_bitrate)
        contract = self.contract
        roles = {_key(contract.sensors): _SENSOR, _key(contract.command): _COMMAND} if contract else {}
        if contract is not None and contract.chassis is not None and "FyfActual" in contract.chassis.by_name:
            roles[_key(contract.chassis)] = _CHASSIS
        # what add needs of a message, found with one lookup per frame
        self._messages = {key: (c, self.stats[key], self.receivers.get(key), roles.get(key))
                          for key, c in self.codecs.items()}

    def _check_keys(self, keys: dict[str, Any]) -> list[str]:
        """Refuse a key file that cannot verify what the vehicle verifies (as ``canhil sim`` refuses it): without
        the key of the command, or, for a DBC without the loop's messages, of any message; notes for keys of
        messages the DBC does not have."""
        where = f"{self.keys_path}: " if self.keys_path is not None else ""
        names = {c.name for c in self.codecs.values()}
        if self.contract is not None and self.contract.command.name not in keys:
            raise SecOCError(f"{where}no key for {self.contract.command.name}")
        if not names & set(keys):
            raise SecOCError(f"{where}no key for any message of the DBC")
        unknown = sorted(set(keys) - names)
        return [f"{where}keys for messages the DBC does not have: {', '.join(unknown)}"] if unknown else []

    @property
    def frames(self) -> int:
        """Frames reviewed (on ``channel``, if one is given)."""
        return sum(self.channels.values())

    def add_all(self, frames: Iterable[LogFrame]) -> None:
        for frame in frames:
            self.add(frame)

    def add(self, frame: LogFrame) -> None:
        _, t, channel, can_id, extended, data, remote, error, fd_flags, dlc, _ = frame
        if self.channel is not None and channel != self.channel:
            return
        channels = self.channels
        channels[channel] = channels.get(channel, 0) + 1
        message = None if error else self._messages.get((can_id, extended))
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        load, bits = self.load, None
        if load is not None:  # the frame as it was on the bus (a secured one with its trailer)
            if error or fd_flags is not None:
                self._add_load(frame)
            else:  # a classical frame (the hot path: its fields as they are, no frame object to make)
                bits = frame_length(can_id, extended, remote, len(data) if dlc is None else dlc, data)
                load.add(t, bits * load.tick_bits)
        checked = self.ids.check(frame, message and message[0])  # SecOC-secured frames go on as their authentic PDU
        if error:
            self.error_frames += 1
            return
        if message is None:
            self.unknown += 1
            return
        self.known += 1
        if remote:
            return
        codec, stats, receiver, role = message
        if checked is None:  # SecOC did not pass it: a finding of the intrusion checks, never the controller's frame
            stats.secoc_unused += 1
            return
        frame = checked
        stats.add(t)
        data = frame.data
        if receiver is None:
            problem = codec.verify(data)
            if problem is not None:
                stats.failed(problem)
                return
        else:  # the receiver's check includes the codec's (length and CRC); the review keeps its own timeouts
            status = receiver.profile_check(data)
            if status is not E2EStatus.OK and status is not E2EStatus.INITIAL:
                stats.failed(status)
                if status is E2EStatus.WRONG_CRC or status is E2EStatus.WRONG_LENGTH:
                    return
                if status is E2EStatus.REPEATED:
                    return  # not new data: a second delay for the same sample would be counted otherwise
            last = self._last_usable.get(receiver)
            if last is not None and t - last > receiver.timeout_ns / NS:
                stats.failed(E2EStatus.NO_NEW_DATA)
            self._last_usable[receiver] = t
        # intact frames, even out of sequence, are true measurements of timing and of what was commanded
        if role is _SENSOR:
            self._add_sensor(codec, t, frame, bits if dlc is None else None)
        elif role is _COMMAND:
            self._add_command(codec, t, frame, bits if dlc is None else None)
        elif role is _CHASSIS:
            c = self.control
            c.chassis_t.append(t)
            c.chassis_fyf.append(float(codec.decode(data, check=False)["FyfActual"]))

    def _add_load(self, frame: LogFrame) -> None:
        load = self.load
        assert load is not None
        if frame.error:
            load.add_bits(frame.timestamp, ERROR_FRAME_BITS)
        elif frame.fd_flags is not None:
            flags = frame.fd_flags
            load.add_fd(frame.timestamp, FdFrame(frame.can_id, frame.data, frame.extended, bool(flags & 1),
                                                 bool(flags & 2)))
        else:
            dlc = frame.dlc if frame.dlc is not None else len(frame.data)
            load.add_bits(frame.timestamp, frame_length(frame.can_id, frame.extended, frame.remote, dlc, frame.data))

    def _add_sensor(self, codec: MessageCodec, t: float, frame: LogFrame, bits: int | None) -> None:
        """``bits``: the frame's exact length if the bus load has counted it as a classical data frame."""
        c = self.control
        values = codec.decode(frame.data, check=False)
        c.sensor_t.append(t)
        c.sensor_st.append(int(values["SampleTime"]))
        c.sensor_steer.append(float(values["SteerWheelReq"]))
        c.sensor_tx_s.append(self._tx_s(frame, bits))  # its exact length as a classical frame (read and checked)

    def _add_command(self, codec: MessageCodec, t: float, frame: LogFrame, bits: int | None) -> None:
        c = self.control
        values = codec.decode(frame.data, check=False)
        echo, fyf = values["EchoSampleTime"], values["FyfDemand"]  # None on a network without them
        c.cmd_t.append(t)
        c.cmd_echo.append(-1 if echo is None else int(echo))
        c.cmd_fyf.append(math.nan if fyf is None else float(fyf))
        c.cmd_status.append(int(values["CtrlStatus"]))
        c.cmd_tx_s.append(0.0 if self._echo else self._tx_s(frame, bits))

    def _tx_s(self, frame: LogFrame, bits: int | None) -> float:
        """A classical frame's exact transmission time, 0 when the bit rate is unknown."""
        if not self.bitrate:
            return 0.0
        if bits is None:
            bits = frame_length(frame.can_id, frame.extended, False, len(frame.data), frame.data)
        return bits / self.bitrate

    # -- results ----------------------------------------------------------------------------------------------
    def result(self) -> dict[str, Any]:
        epoch = self.first_t is not None and self.first_t > EPOCH_THRESHOLD_S
        out: dict[str, Any] = {
            "frames": self.frames, "known_frames": self.known, "unknown_frames": self.unknown,
            "error_frames": self.error_frames, "channels": dict(self.channels),
            "start_s": self.first_t, "end_s": self.last_t,
            "duration_s": None if self.first_t is None else self.last_t - self.first_t,
            "time_base": "epoch" if epoch else "ecu",
            "messages": [s.to_dict() for s in self.stats.values() if s.count],
            "bus_load": self.load.to_dict() if self.load is not None else None,
            "notes": [],
            "intrusion": self.ids.result(),
        }
        if self.load is None:
            out["notes"].append("bus load not computed: give --bitrate (or --summary of the run)")
        if len(self.channels) > 1 and self.channel is None:
            out["notes"].append(f"several channels in one review ({', '.join(self.channels)}): use --channel")
        out["notes"] += self._security_notes()
        if self.ids.gap_note and self.error_frames:
            out["notes"].append(self.ids.gap_note)
        if self.contract is None:
            out["notes"].append(f"no loop review: {self.contract_problem}")
            out["loop_delay_s"] = out["saturation"] = out["ctrl_status"] = None
            out["oscillation"] = out["fallback"] = out["verdict"] = None
            return out
        contract = self.contract
        wrap_s = contract.sample_time_wrap_ms / 1000
        sampled = "SampleTime" in contract.sensors.by_name
        offset = _clock_offset(self.control, wrap_s) if epoch and sampled else 0.0
        if epoch and sampled and self.bitrate is None:
            out["notes"].append("epoch timestamps without --bitrate: the clock offset estimate ignores the sensor "
                                "frame's transmission time, so delays may read that much short")
        out["clock_offset_s"] = offset
        out["network"] = contract.roles.describe()
        if sampled:
            instants = _sample_instants(self.control, wrap_s, offset)
            grid = None
        else:
            grid = None if epoch else (contract.sensors.cycle_time_ms or 10) / 1000
            instants = _grid_instants(self.control, grid)
        if contract.echo:
            out["loop_delay_s"] = _loop_delays(self.control, instants, wrap_s)
        else:
            period = (contract.command.cycle_time_ms or 10) / 1000
            out["loop_delay_s"] = _loop_delays_without_echo(self.control, instants, period)
            out["notes"] += _no_echo_notes(sampled, grid, self.bitrate, period)
        out["oscillation"] = _oscillation(self.control, instants, contract)
        out["saturation"] = self._saturation(out["oscillation"]["window_s"])
        out["ctrl_status"] = self._ctrl_status()
        out["fallback"] = self._fallback()
        out["verdict"] = _verdict(out, self.limits) if self.limits.tau_max_s is not None else None
        return out

    def _security_notes(self) -> list[str]:
        notes = list(self.key_notes)
        unverified = self.ids.unverified
        if unverified:
            counts = ", ".join(f"{name} {n}" for name, n in unverified.items())
            notes.append(f"SecOC-secured frames not verified ({counts}): give --secoc KEYS.toml, or the review takes "
                         "them as authentic")
        return notes

    def _fallback(self) -> dict[str, Any]:
        """The vehicle ECU's fallbacks to the driver's steering, replayed on the commands of the log: it steers
        with the controller from the first applied command (ACTIVE, SATURATED) and falls back at a command
        that is not applied (INIT, FALLBACK) or when none came for :data:`VEHICLE_COMMAND_TIMEOUT_S`."""
        c, timeout = self.control, VEHICLE_COMMAND_TIMEOUT_S
        applied = {raw: _applied(raw) for raw in set(c.cmd_status)}
        episodes: list[dict[str, float | None]] = []
        count, controlled, closed_at, last, start = 0, False, None, 0.0, None
        steered, since = 0.0, 0.0  # time steered by the controller, and since when it steers now
        for t, status in zip(c.cmd_t, c.cmd_status):
            if controlled and t - last > timeout:
                controlled, start, count = False, last + timeout, count + 1
                steered += start - since
            if applied[status]:
                if start is not None and len(episodes) < MAX_EPISODES:
                    episodes.append({"start": start, "end": t})
                if not controlled:
                    since = t
                controlled, last, start = True, t, None
                closed_at = t if closed_at is None else closed_at
            elif controlled:
                controlled, start, count = False, t, count + 1
                steered += t - since
        end = self.last_t if self.last_t is not None else 0.0
        if controlled and end - last > timeout:
            controlled, start, count = False, last + timeout, count + 1
            steered += start - since
        if controlled:
            steered += end - since
        if start is not None and len(episodes) < MAX_EPISODES:
            episodes.append({"start": start, "end": None})  # not closed again before the log ends
        span = end - self.first_t if self.first_t is not None else 0.0
        return {"command_timeout_s": timeout, "loop_closed_at_s": closed_at, "events": count,
                "steered_fraction": steered / span if span > 0 else None, "episodes": episodes}

    def _saturation(self, window: tuple[float, float] | None = None) -> dict[str, Any]:
        c = self.control
        assert self.contract is not None
        if "FyfDemand" not in self.contract.command.by_name:
            return {"commands": len(c.cmd_fyf), "u_max": self.limits.u_max, "u_max_source": None, "resolution": None,
                    "fraction": None, "max_abs_fyf_demand": None, "episodes": [], "episode_count": 0,
                    "note": "the network's command carries no force demand"}
        if not c.cmd_fyf:
            return {"commands": 0, "u_max": self.limits.u_max, "u_max_source": None, "resolution": None,
                    "fraction": None, "max_abs_fyf_demand": None, "episodes": [], "episode_count": 0,
                    "after_steering": None}
        max_abs = max(abs(x) for x in c.cmd_fyf)
        assert self.contract is not None
        command = self.contract.command
        resolution = command.by_name["FyfDemand"].scale
        if self.limits.u_max is not None:
            u_max, source = self.limits.u_max, "controller file"
        else:  # never from the commands being judged: a log would always reach its own largest value
            name, factor, _ = command.origin.get("FyfDemand", ("FyfDemand", 1.0, "N"))
            u_max, source = _range_limit(command.message.get_signal_by_name(name)), f"DBC range of {name}"
            u_max = None if u_max is None else u_max * factor
        if u_max is None:
            return {"commands": len(c.cmd_fyf), "u_max": None, "u_max_source": "unknown (give --controller)",
                    "resolution": resolution, "fraction": None, "max_abs_fyf_demand": max_abs, "episodes": [],
                    "episode_count": 0, "after_steering": None}
        limit = u_max - resolution / 2 - 1e-9
        at_limit = (abs(x) >= limit for x in c.cmd_fyf)
        episodes, count, _ = _episodes(c.cmd_t, at_limit, keep=lambda flag: flag)
        saturated = sum(1 for x in c.cmd_fyf if abs(x) >= limit)
        after = None
        if window is not None:  # the oscillation measure's window: from 0.5 s after the steering ended
            late = [abs(x) >= limit for t, x in zip(c.cmd_t, c.cmd_fyf) if window[0] <= t <= window[1]]
            after = {"window_s": list(window), "commands": len(late),
                     "fraction": sum(late) / len(late) if late else None}
        return {"commands": len(c.cmd_fyf), "u_max": u_max, "u_max_source": source, "resolution": resolution,
                "fraction": saturated / len(c.cmd_fyf), "max_abs_fyf_demand": max_abs,
                "episodes": [{"start": a, "end": b} for _, a, b, _ in episodes], "episode_count": count,
                "after_steering": after}

    def _ctrl_status(self) -> dict[str, Any]:
        assert self.contract is not None
        if not self.contract.status:
            return {"counts": {}, "episode_count": 0, "episodes": [],
                    "note": "the network's command has no status: every valid command is applied"}
        label = {raw: _status_label(raw) for raw in set(self.control.cmd_status)}  # a lookup per value, not per command
        labels = (label[s] for s in self.control.cmd_status)
        episodes, count, counts = _episodes(self.control.cmd_t, labels,
                                            keep=lambda label: label != CtrlStatus.ACTIVE.name)
        return {"counts": dict(counts), "episode_count": count,
                "episodes": [{"status": k, "start": a, "end": b, "commands": n} for k, a, b, n in episodes]}


def _range_limit(signal: Any) -> float | None:
    """The largest magnitude of a signal's DBC range, None when the DBC gives none (or ``[0|0]``)."""
    bounds = [abs(b) for b in (signal.minimum, signal.maximum) if b is not None]
    return max(bounds) if bounds and max(bounds) > 0 else None


def _status_label(raw: int) -> str:
    status = CtrlStatus.of(raw)
    return status.name if status is not None else str(raw)


def _applied(raw: int) -> bool:
    """Was a command with this ``CtrlStatus`` computed from the sample it echoes (ACTIVE, SATURATED)?"""
    status = CtrlStatus.of(raw)
    return status is not None and status.applied


def _key(codec: MessageCodec) -> tuple[int, bool]:
    return codec.frame_id, codec.extended


def _episodes(times: Iterable[float], keys: Iterable[Any], keep: Any) -> tuple[list, int, Counter]:
    """Runs of equal consecutive keys that ``keep`` selects: the first :data:`MAX_EPISODES` as (key, first
    time, last time, length), how many there were, and how often each key occurred."""
    runs, count, counts = [], 0, Counter()
    for key, group in itertools.groupby(zip(times, keys), key=lambda tk: tk[1]):
        members = list(group)
        counts[key] += len(members)
        if keep(key):
            count += 1
            if len(runs) < MAX_EPISODES:
                runs.append((key, members[0][0], members[-1][0], len(members)))
    return runs, count, counts


def _clock_offset(c: ControlFrames, wrap_s: float) -> float:
    """Log clock minus ECU clock, modulo the wrap: see the module docstring."""
    if not c.sensor_t:
        return 0.0
    import numpy as np

    r = np.mod(np.frombuffer(c.sensor_t) - np.asarray(c.sensor_st) / 1000, wrap_s)
    tx = np.frombuffer(c.sensor_tx_s)
    # the residues cluster (delays << wrap); start the cluster after the largest circular gap between them
    ordered = np.sort(r)
    gaps = np.diff(ordered, append=ordered[0] + wrap_s)
    start = ordered[(int(np.argmax(gaps)) + 1) % len(ordered)]
    return float(start + np.min(np.mod(r - start, wrap_s) - tx))


def _sample_instants(c: ControlFrames, wrap_s: float, offset: float) -> array:
    """The sampling instant (log time) of every sensor frame."""
    wrap_ms = round(wrap_s * 1000)
    return array("d", (sample_instant(t, st, wrap_ms, offset) for t, st in zip(c.sensor_t, c.sensor_st)))


def _grid_instants(c: ControlFrames, grid_s: float | None) -> array:
    """The sampling instants of sensor frames that carry no sample time: the last instant of the sensor period's
    grid of the log's clock before each frame (where canhil's vehicle ECU samples), or without a grid (the log's
    clock is not the ECU's) the frame's end."""
    if grid_s is None:
        return array("d", c.sensor_t)
    return array("d", (math.floor(t / grid_s + 1e-9) * grid_s for t in c.sensor_t))


def _loop_delays(c: ControlFrames, instants: array, wrap_s: float) -> dict[str, Any]:
    """Delays of the applied commands (ACTIVE, SATURATED): INIT/FALLBACK ones were not computed from the
    sample they echo."""
    matcher: LoopDelay[float] = LoopDelay(wrap_s)
    delays = array("d")
    i, n = 0, len(c.sensor_t)
    applied = {raw: _applied(raw) for raw in set(c.cmd_status)}  # CtrlStatus looked up per value, not per command
    for t_cmd, echo, status in zip(c.cmd_t, c.cmd_echo, c.cmd_status):
        while i < n and c.sensor_t[i] <= t_cmd:
            matcher.sensor(c.sensor_st[i], instants[i])
            i += 1
        if applied[status]:
            delay = matcher.command(echo, t_cmd)
            if delay is not None:
                delays.append(delay)
    return _delay_statistics(delays, matcher.unmatched)


def _delay_statistics(delays: array, unmatched: int) -> dict[str, Any]:
    out: dict[str, Any] = {"count": len(delays), "unmatched": unmatched}
    if not delays:
        return out | {"min": None, "median": None, "p99": None, "max": None, "mean": None, "histogram": None}
    import numpy as np

    figures = delay_figures(delays)  # as the vehicle ECU counts them: the same median as its run summary
    counts, edges = np.histogram(np.frombuffer(delays), bins=HISTOGRAM_BINS)
    return out | {k: figures[f"{k}_s"] for k in ("min", "median", "p99", "max", "mean")} | {
        "histogram": {"edges": edges.tolist(), "counts": counts.tolist()}}


def _oscillation(c: ControlFrames, instants: array, contract: Contract) -> dict[str, Any]:
    """The oscillation measure on the log's Fyf and δ_sw (see the module docstring for how they are sampled)."""
    chassis, sensors = contract.chassis, contract.sensors
    has_fyf = chassis is not None and "FyfActual" in chassis.by_name
    fyf_name = f"{chassis.name}.{chassis.dbc_name('FyfActual')}" if has_fyf else "no front force"
    out: dict[str, Any] = {"fyf": fyf_name, "steer": f"{sensors.name}.{sensors.dbc_name('SteerWheelReq')}",
                           "samples": 0, "fyf_hf_rms_n": None, "fyf_hf_peak_hz": None, "window_s": None,
                           "problem": None}
    if not has_fyf:
        return out | {"problem": "the network sends no front axle force (chassis.front_force)"}
    if not c.chassis_t or not c.sensor_t:
        return out | {"problem": f"no intact {chassis.name} and {sensors.name} frames"}
    import numpy as np

    chassis_t = np.frombuffer(c.chassis_t)
    sensor = np.searchsorted(np.frombuffer(c.sensor_t), chassis_t, side="right") - 1  # latest sensor frame before
    keep = sensor >= 0
    keep[1:] &= sensor[1:] != sensor[:-1]  # one chassis sample per sampling instant
    sensor = sensor[keep]
    t = np.frombuffer(instants)[sensor]
    fyf, steer = np.frombuffer(c.chassis_fyf)[keep], np.frombuffer(c.sensor_steer)[sensor]
    ok = t > np.concatenate(([-np.inf], np.maximum.accumulate(t)[:-1]))  # strictly increasing: a grid needs it
    t, fyf, steer = t[ok], fyf[ok], steer[ok]
    if t.size < MIN_SAMPLES:
        return out | {"samples": int(t.size), "problem": f"{t.size} samples of Fyf: too few"}
    step = float(np.median(np.diff(t)))
    points = int(round((t[-1] - t[0]) / step)) + 1
    if points > 2 * t.size:  # memory follows the frames, never a spacing the log's values make up
        return out | {"samples": int(t.size), "problem": f"the sampling instants are not regular (median spacing "
                                                         f"{step * 1000:.3g} ms, {t.size} samples over "
                                                         f"{t[-1] - t[0]:.3g} s)"}
    grid = t[0] + step * np.arange(points)
    osc = fyf_oscillation(grid, np.interp(grid, t, fyf), np.interp(grid, t, steer))
    problem = None if osc.window_s is not None else \
        "the driver's request δ_sw does not return to 0 for 0.6 s before the log ends"
    return out | {"samples": int(t.size), "sample_period_s": step, "fyf_hf_rms_n": osc.rms_n,
                  "fyf_hf_peak_hz": osc.peak_hz, "window_s": None if osc.window_s is None else list(osc.window_s),
                  "problem": problem}


class Check(NamedTuple):
    """One named check of a verdict: ``value`` against ``limit`` (``value <= limit``, or ``>=`` where
    ``relation`` says so); ``passed`` None when it was skipped, ``message`` saying why or what failed (the fields
    of :class:`canhil.hil.verdict.Check`, the HIL verdict's, with the unit and the relation)."""

    name: str
    value: float | int | None
    limit: float | int | None
    unit: str
    passed: bool | None
    message: str = ""
    relation: str = "<="

    @property
    def status(self) -> str:
        return "skipped" if self.passed is None else "passed" if self.passed else "failed"

    def to_dict(self) -> dict[str, Any]:
        return {**self._asdict(), "status": self.status}


def _judged(name: str, value: float | int, limit: float | int, unit: str, failure: str,
            relation: str = "<=") -> Check:
    passed = value >= limit if relation == ">=" else value <= limit
    return Check(name, value, limit, unit, passed, "" if passed else failure, relation)


def verdict_checks(out: dict[str, Any], limits: Limits) -> list[Check]:
    """The checks a controller engineer reads a closed-loop log by (named to read like the HIL verdict's):

    * ``loop_closed`` — the controller steered the car (as the vehicle's fallbacks are replayed, below) for at
      least 90 % of the log's time, as the HIL verdict asks of a run;
    * ``loop_delay_bound`` — the longest loop delay within the controller's τ_max (failed when commands were
      applied but none echoes a sample of the log);
    * ``limits_respected`` — no |FyfDemand| above u_max (plus half the signal's resolution: it travels
      quantised);
    * ``no_oscillation`` — Fyf above 3 Hz after the steering (:mod:`canhil.control.measures`) at most 5 % of
      u_max in RMS;
    * ``no_saturation_after_steering`` — at most 5 % of the commands at ±u_max in that same window, when the
      driver no longer asks for anything (a limit cycle sits at the clamp);
    * ``no_fallback`` — the vehicle never fell back to the driver once the loop had closed (a command not
      applied, or none for 50 ms).
    """
    assert limits.tau_max_s is not None
    delay, sat, osc, fallback = out["loop_delay_s"], out["saturation"], out["oscillation"], out["fallback"]
    steered = fallback["steered_fraction"]
    if steered is None:
        checks = [Check("loop_closed", None, LOOP_CLOSED_FRACTION, "fraction", None, "the log spans no time", ">=")]
    else:
        checks = [_judged("loop_closed", steered, LOOP_CLOSED_FRACTION, "fraction",
                          f"the controller steered {steered * 100:.1f} % of the log (at least "
                          f"{LOOP_CLOSED_FRACTION * 100:g} %)", ">=")]
    if delay["count"]:
        checks.append(_judged("loop_delay_bound", delay["max"], limits.tau_max_s, "s",
                              f"max loop delay {delay['max'] * 1000:.3f} ms exceeds tau_max "
                              f"{limits.tau_max_s * 1000:g} ms"))
    elif fallback["loop_closed_at_s"] is not None:
        checks.append(Check("loop_delay_bound", None, limits.tau_max_s, "s", False,
                            "no loop delay could be measured (no matched sensor/command pairs)"))
    else:
        checks.append(Check("loop_delay_bound", None, limits.tau_max_s, "s", None, "no command was applied"))
    u_max, max_fyf = limits.u_max, sat["max_abs_fyf_demand"]
    if u_max is None or max_fyf is None:
        why = "u_max unknown" if u_max is None else "no command"
        checks.append(Check("limits_respected", max_fyf, u_max, "N", None, why))
    else:
        passed = max_fyf <= u_max + sat["resolution"] / 2
        checks.append(Check("limits_respected", max_fyf, u_max, "N", passed,
                            "" if passed else f"|FyfDemand| reached {max_fyf:g} N, above u_max {u_max:g} N"))
    rms = osc["fyf_hf_rms_n"]
    if u_max is None or rms is None:
        checks.append(Check("no_oscillation", rms, None if u_max is None else oscillation_limit(u_max), "N", None,
                            "u_max unknown" if u_max is None else osc["problem"]))
    else:
        limit = oscillation_limit(u_max)
        checks.append(_judged("no_oscillation", rms, limit, "N",
                              f"Fyf oscillates after the steering: {rms:.1f} N RMS above 3 Hz at "
                              f"{osc['fyf_hf_peak_hz']:.1f} Hz (limit {limit:.1f} N, 5 % of u_max)"))
    after = sat["after_steering"]
    if after is None or after["fraction"] is None:
        why = "u_max unknown" if u_max is None else osc["problem"] or "no command after the steering"
        checks.append(Check("no_saturation_after_steering", None, SATURATION_AFTER_STEERING, "fraction", None, why))
    else:
        checks.append(_judged("no_saturation_after_steering", after["fraction"], SATURATION_AFTER_STEERING, "fraction",
                              f"{after['fraction'] * 100:.1f} % of the commands at ±u_max after the steering "
                              f"ended (limit {SATURATION_AFTER_STEERING * 100:g} %)"))
    if fallback["loop_closed_at_s"] is None:
        checks.append(Check("no_fallback", None, 0, "events", None, "the loop never closed"))
    else:
        checks.append(_judged("no_fallback", fallback["events"], 0, "events",
                              f"the vehicle fell back to the driver {fallback['events']} times after the loop "
                              f"closed (a command not applied, or none for "
                              f"{fallback['command_timeout_s'] * 1000:g} ms)"))
    return checks


def _loop_delays_without_echo(c: ControlFrames, instants: array, period_s: float) -> dict[str, Any]:
    """Delays of the applied commands from the newest sensor frame delivered before each was sent (see the module
    docstring), at the sensor frames' sampling ``instants``; the sending instants on the command period's grid."""
    matcher: NewestSample[float] = NewestSample()
    delays = array("d")
    i, n = 0, len(c.sensor_t)
    applied = {raw: _applied(raw) for raw in set(c.cmd_status)}
    starts = [t - tx for t, tx in zip(c.cmd_t, c.cmd_tx_s)]
    phase = _phase(starts, period_s)
    for t_cmd, start, status in zip(c.cmd_t, starts, c.cmd_status):
        while i < n and c.sensor_t[i] <= t_cmd:
            matcher.sensor(instants[i], c.sensor_t[i])
            i += 1
        if applied[status]:
            sent = phase + math.floor((start - phase) / period_s + 1e-9) * period_s
            delay = matcher.command(sent, t_cmd)
            if delay is not None:
                delays.append(delay)
    return _delay_statistics(delays, matcher.unmatched)


def _phase(starts: list[float], period_s: float) -> float:
    """The earliest of the instants modulo the period, read circularly (after the largest gap between the
    residues, as :func:`_clock_offset` does): the phase of a periodic sender's grid."""
    if not starts:
        return 0.0
    residues = sorted(t % period_s for t in starts)
    gaps = [b - a for a, b in zip(residues, residues[1:])] + [residues[0] + period_s - residues[-1]]
    return residues[(gaps.index(max(gaps)) + 1) % len(residues)]


def _no_echo_notes(sampled: bool, grid_s: float | None, bitrate: int | None, period_s: float) -> list[str]:
    notes = ["the command echoes no sample: delays from the newest sensor frame delivered before the command was "
             f"sent, the sending instants estimated on the {1e3 * period_s:g} ms grid of a periodic controller"]
    if bitrate is None:
        notes.append("no --bitrate: a command's start is taken as its end")
    if not sampled and grid_s is not None:
        notes.append(f"the network sends no sample time: sampling instants taken on the {1e3 * grid_s:g} ms grid "
                     "of the sensor period (where canhil's vehicle ECU samples)")
    elif not sampled:
        notes.append("the network sends no sample time and the log's clock is not the ECU's: delays from the "
                     "sensor frame's end, without its own response time")
    return notes


def _verdict(out: dict[str, Any], limits: Limits) -> dict[str, Any]:
    checks = verdict_checks(out, limits)
    return {"passed": not any(c.passed is False for c in checks), "tau_max_s": limits.tau_max_s,
            "max_delay_s": out["loop_delay_s"]["max"], "u_max": limits.u_max,
            "max_abs_fyf_demand": out["saturation"]["max_abs_fyf_demand"],
            "reasons": [c.message for c in checks if c.passed is False],
            "checks": [c.to_dict() for c in checks]}
