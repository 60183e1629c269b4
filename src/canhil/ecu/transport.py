"""The ECUs' transports: python-can (any interface, opened with clear errors), or an in-process hand-off.

Only this module and the ECU runtime's construction know whether the transport is python-can (the
``virtual`` interface, SocketCAN) or the in-process :class:`LocalChannel` of ``canhil sim``; the ECU logic
sees :class:`canhil.bus.frame.Frame` objects and a ``send`` callable.

python-can is imported by the functions that open and drive one of its buses, not by this module: its
import (asyncio, its log formats, entry points) costs about 0.1 s, which ``canhil sim`` does not need.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from canhil.bus.canfd import FdFrame
from canhil.bus.frame import Frame
from canhil.errors import InputError, TransportError

if TYPE_CHECKING:
    import can

# Interfaces that send traffic off this host are refused outright.
_FORBIDDEN = {"udp_multicast": "it sends multicast datagrams that can leave the host; use virtual or socketcan/vcan"}


def _python_can() -> Any:
    """python-can, imported on first use (see the module's docstring)."""
    import can
    import can.interfaces.virtual

    return can


def open_bus(interface: str, channel: str, *, receive_own_messages: bool = False) -> can.BusABC:
    """A python-can bus; every failure becomes a one-line :class:`TransportError` naming interface and channel."""
    can = _python_can()
    if interface in _FORBIDDEN:
        raise InputError(f"interface {interface!r} is not allowed: {_FORBIDDEN[interface]}")
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(i for i in can.interfaces.VALID_INTERFACES if i not in _FORBIDDEN))
        raise InputError(f"unknown interface {interface!r} (python-can knows: {known})")
    kwargs: dict = {"receive_own_messages": receive_own_messages}
    if interface == "virtual":
        kwargs["preserve_timestamps"] = True
    elif interface == "socketcan":
        kwargs["fd"] = True  # CAN FD frames too (the SecOC-secured command); needs an FD interface to send them
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if isinstance(exc, OSError) and getattr(exc, "errno", None) == 97:
            detail = "this kernel has no SocketCAN (AF_CAN unsupported)"
        raise TransportError(f"cannot open {interface} channel {channel!r}: {detail}") from None


def to_frame(msg: can.Message) -> Frame | FdFrame:
    """A classical or CAN FD frame from a python-can message (error frames are not part of this network)."""
    if msg.is_fd:
        return FdFrame(msg.arbitration_id, bytes(msg.data), extended=msg.is_extended_id,
                       brs=msg.bitrate_switch, esi=msg.error_state_indicator)
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    return Frame(msg.arbitration_id, data, extended=msg.is_extended_id, remote=msg.is_remote_frame,
                 dlc=msg.dlc if msg.is_remote_frame else None)


class Transport:
    """One ECU's connection: ``send(frame)`` and a clock poller that hands received frames to ``on_frame``."""

    def __init__(self, bus: can.BusABC, on_frame: Callable[[Frame], None], now_s: Callable[[], float],
                 on_send: Callable[[Frame], None] | None = None) -> None:
        can = _python_can()
        self.bus = bus
        self._on_frame = on_frame
        self._now_s = now_s
        self._wanted: set[tuple[int, bool]] | None = None
        self._scratch = can.Message(check=False)
        self._can_error = can.CanError
        self._filter_here = isinstance(bus, can.interfaces.virtual.VirtualBus)
        self.on_send = on_send  # told of every frame sent
        self.sent = 0
        self.received = 0
        self.timestamp_s = 0.0  # python-can's timestamp of the frame being handed to on_frame

    def accept_only(self, frames: Iterable[tuple[int, bool]]) -> None:
        """Receive only these (frame id, extended) frames.

        Real interfaces get the filters (SocketCAN applies them in the kernel). On the virtual interface we
        filter here instead: python-can's software filter makes ``recv(0)`` return None at the first rejected
        message even when accepted ones are queued behind it.
        """
        self._wanted = set(frames)
        if not self._filter_here:
            self.bus.set_filters([{"can_id": i, "can_mask": 0x1FFFFFFF if ext else 0x7FF, "extended": ext}
                                  for i, ext in self._wanted])

    def send(self, frame: Frame | FdFrame) -> None:
        # One message object, refilled per frame: every python-can backend copies or serialises it before
        # send() returns, and building a new Message per frame was a tenth of a virtual-time run.
        msg = self._scratch
        msg.timestamp = self._now_s()
        msg.arbitration_id = frame.can_id
        msg.is_extended_id = frame.extended
        msg.is_remote_frame = frame.remote
        fd = type(frame) is FdFrame
        msg.is_fd = fd
        msg.bitrate_switch = fd and frame.brs
        msg.error_state_indicator = fd and frame.esi
        msg.dlc = len(frame.data) if fd else frame.dlc if frame.dlc is not None else len(frame.data)
        msg.data = b"" if frame.remote else frame.data
        try:
            self.bus.send(msg)
        except self._can_error as exc:
            raise TransportError(f"send failed on {self.bus.channel_info}: {exc}") from None
        self.sent += 1
        if self.on_send is not None:
            self.on_send(frame)

    def poll(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a message, then drain all that are queued; True if any came."""
        handled = False
        while True:
            try:
                msg = self.bus.recv(timeout)
            except self._can_error as exc:
                raise TransportError(f"receive failed on {self.bus.channel_info}: {exc}") from None
            if msg is None:
                return handled
            timeout = 0.0
            handled = True
            if msg.is_error_frame or (
                    self._wanted is not None and (msg.arbitration_id, msg.is_extended_id) not in self._wanted):
                continue
            self.received += 1
            self.timestamp_s = msg.timestamp
            self._on_frame(to_frame(msg))

    def close(self) -> None:
        self.bus.shutdown()


class LocalChannel:
    """A bus between transports of one process that share one virtual clock (``canhil sim``).

    Written here rather than using python-can's ``virtual`` interface, which does the same job across
    threads: it deep-copies every message for every receiver and passes it through a locked
    ``queue.Queue``, and that hand-off was a fifth of a virtual-time run. In one thread, with frames that
    are immutable records nobody can change after sending, each receiver can be handed the sender's own
    object through a plain deque. What a receiver gets, and in what order, is what the python-can round
    trip gives (:func:`received_as`)."""

    def __init__(self) -> None:
        self.members: list[LocalTransport] = []

    def join(self, on_frame: Callable[[Frame], None],
             on_send: Callable[[Frame], None] | None = None) -> LocalTransport:
        member = LocalTransport(self, on_frame, on_send)
        self.members.append(member)
        return member


def received_as(frame: Frame | FdFrame) -> Frame | FdFrame:
    """The frame a receiver gets for ``frame`` over python-can: a data frame's DLC becomes its length
    (python-can carries a raw DLC of 9..15 of 8 bytes, :func:`to_frame` does not keep it)."""
    if type(frame) is Frame and not frame.remote and frame.dlc != len(frame.data):
        return Frame(frame.can_id, frame.data, frame.extended)
    return frame


class LocalTransport:
    """One ECU's end of a :class:`LocalChannel`, with :class:`Transport`'s interface."""

    def __init__(self, channel: LocalChannel, on_frame: Callable[[Frame], None],
                 on_send: Callable[[Frame], None] | None = None) -> None:
        self._channel = channel
        self._on_frame = on_frame
        self._inbox: deque[Frame | FdFrame] = deque()
        self._wanted: set[tuple[int, bool]] | None = None
        self.on_send = on_send  # told of every frame sent
        self.sent = 0
        self.received = 0

    def accept_only(self, frames: Iterable[tuple[int, bool]]) -> None:
        """Receive only these (frame id, extended) frames; the others are not even queued for this end."""
        self._wanted = set(frames)

    def send(self, frame: Frame | FdFrame) -> None:
        key = (frame.can_id, frame.extended)
        for member in self._channel.members:
            if member is not self and (member._wanted is None or key in member._wanted):
                member._inbox.append(received_as(frame))
        self.sent += 1
        if self.on_send is not None:
            self.on_send(frame)

    def poll(self, timeout: float) -> bool:
        """Hand every queued frame to ``on_frame``; True if any was queued. Nothing arrives while waiting
        in one thread, so ``timeout`` is not waited for."""
        inbox = self._inbox
        if not inbox:
            return False
        while inbox:
            self.received += 1
            self._on_frame(inbox.popleft())
        return True

    def close(self) -> None:
        self._channel.members.remove(self)
