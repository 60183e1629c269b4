"""The vehicle ECU on a real bus (``--bus wire``): no emulated arbitration, the wire's own timing.

A real CAN adapter with a real ECU behind it, or vcan, carries the frames, and that bus's own timing is what
the loop sees. So this ECU hands each of its frames to the transport the moment it makes it, and a command
takes effect the moment it is received. A command's loop delay runs from the sampling instant of the sample it
echoes (on a network without echo: of the newest sample this ECU sent before the command was received) to the
command's receive timestamp (python-can's ``Message.timestamp``: the kernel's on SocketCAN, the
adapter's where it stamps in hardware); the time this host then took to handle it is reported apart
(``apply_lateness_s``), not counted in the loop. There is no restbus: a real bus has the rest of its ECUs.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from canhil.bus.frame import Frame
from canhil.bus.stats import ResponseStats, delay_summary
from canhil.bus.tracelog import WireWriter
from canhil.clock import NS_PER_S, Clock
from canhil.codec.messages import Contract, MessageCodec
from canhil.ecu.vehicle_ecu import LCC, SensorFrame, VehicleConfig, VehicleSide

WIRE_TIMING = "wire"  # the summary's ``bus_timing`` on a real bus ("emulated" on the emulated one)
# A receive timestamp this far from the host's clock is on another time base (an adapter's own, or seconds since
# the bus was opened): the command is then taken as received when handled, and counted in ``unstamped_commands``
MAX_STAMP_AGE_S = 10.0
MAX_STAMP_AHEAD_S = 0.001  # a timestamp a little ahead of time.time(): the two clock reads were not at once


class WireVehicleEcu(VehicleSide):
    """The plant and its sensors on a real bus: own frames go out at once, commands act when received.

    ``receive_timestamp`` (set by the real-time runner) says python-can's timestamp of the frame being handed
    to :meth:`on_frame`, in seconds since the epoch; without it (virtual time) a command is received when it
    is handled. ``trace`` writes the wire as this ECU saw it: its own frames when sent, commands at their
    receive instants.
    """

    def __init__(self, clock: Clock, contract: Contract, config: VehicleConfig, send: Callable[[Frame], None],
                 trace: WireWriter | None = None) -> None:
        super().__init__(clock, contract, config, send)
        self.trace = trace
        self.receive_timestamp: Callable[[], float] | None = None
        self.frames: Counter[str] = Counter()  # frames sent and commands received, by message
        self.apply_lateness = ResponseStats()  # received → handled, ns
        self.unstamped = 0  # commands whose receive timestamp was not on this host's clock
        self._time_scale: float = getattr(clock, "time_scale", 1.0)  # wall seconds per emulated second

    def on_frame(self, frame: Frame) -> None:
        """A command (or another frame with its identifier) from the wire: it takes effect now."""
        codec = self.contract.command
        if frame.can_id != codec.frame_id or frame.extended != codec.extended:
            return
        received, now = self._received_ns()
        self.frames[codec.name] += 1
        self.apply_lateness.add(now - received)
        if self.trace is not None:
            self.trace.write(received / NS_PER_S, frame)
        self._use_command(frame.data, LCC, received)

    def _received_ns(self) -> tuple[int, int]:
        """When the frame being handled was received, and now, on this ECU's clock (received never after now).

        The host's clock and this ECU's are read one right after the other, so that a pause of the process
        between the two reads cannot make the frame look received before it was sent."""
        if self.receive_timestamp is None:
            now = self.clock.now()
            return now, now
        age_s = time.time() - self.receive_timestamp()
        now = self.clock.now()
        if not -MAX_STAMP_AHEAD_S <= age_s <= MAX_STAMP_AGE_S:
            self.unstamped += 1
            return now, now
        return now - max(0, round(age_s * NS_PER_S / self._time_scale)), now

    def _queue_own(self, codec: MessageCodec, data: bytes, tag: object) -> None:
        frame = Frame(codec.frame_id, data, extended=codec.extended)
        self._send(frame)
        self.frames[codec.name] += 1
        if type(tag) is SensorFrame:  # a network without echo: the loop delay counts from the newest sample sent
            self._newest.sensor(tag.sampled_ns, self.clock.now())
        if self.trace is not None:
            self.trace.write(self.clock.now() / NS_PER_S, frame)

    def finish(self) -> dict[str, Any]:
        """Bring the plant up to now, free what the plant holds, return the summary: the bus figures are what
        this ECU counted on the wire (no load, response times or error frames: the wire's own, which it does not
        see)."""
        now = self.clock.now()
        self._advance_plant(now)
        self.plant.close()
        frames = dict(sorted(self.frames.items()))
        figures = {"frames": frames, "lost_frames": None, "response_s": None,
                   "frames_per_s": sum(frames.values()) / (now / NS_PER_S) if now > 0 else 0.0,
                   "bus_load": None, "error_frames": None}
        summary = self.metrics.summary(figures)
        summary["loop_delay_s"] = delay_summary(self.loop_delay)
        summary["apply_lateness_s"] = delay_summary(self.apply_lateness)
        summary["unstamped_commands"] = self.unstamped
        summary["bus"] = {"name": WIRE_TIMING, "restbus": False,
                          "description": "a real bus: no emulated arbitration, the wire's own timing"}
        summary["bus_timing"] = WIRE_TIMING
        self._add_plant_and_commands(summary)
        return summary
