"""The python-can side of an ECU: open a bus with clear errors, convert frames, drain received messages.

Only this module and the ECU runtime's construction know whether the transport is the in-process ``virtual``
interface or SocketCAN; the ECU logic sees :class:`canhil.bus.frame.Frame` objects and a ``send`` callable.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import can
import can.interfaces.virtual

from canhil.bus.canfd import FdFrame
from canhil.bus.frame import Frame
from canhil.errors import InputError, TransportError

# Interfaces that send traffic off this host are refused outright.
_FORBIDDEN = {"udp_multicast": "it sends multicast datagrams that can leave the host; use virtual or socketcan/vcan"}


def open_bus(interface: str, channel: str, *, receive_own_messages: bool = False) -> can.BusABC:
    """A python-can bus; every failure becomes a one-line :class:`TransportError` naming interface and channel."""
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
        self.bus = bus
        self._on_frame = on_frame
        self._now_s = now_s
        self._wanted: set[tuple[int, bool]] | None = None
        self._scratch = can.Message(check=False)
        self.on_send = on_send  # told of every frame sent (the virtual clock uses it to know when to poll)
        self.sent = 0
        self.received = 0

    def accept_only(self, frames: Iterable[tuple[int, bool]]) -> None:
        """Receive only these (frame id, extended) frames.

        Real interfaces get the filters (SocketCAN applies them in the kernel). On the virtual interface we
        filter here instead: python-can's software filter makes ``recv(0)`` return None at the first rejected
        message even when accepted ones are queued behind it.
        """
        self._wanted = set(frames)
        if not isinstance(self.bus, can.interfaces.virtual.VirtualBus):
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
        except can.CanError as exc:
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
            except can.CanError as exc:
                raise TransportError(f"receive failed on {self.bus.channel_info}: {exc}") from None
            if msg is None:
                return handled
            timeout = 0.0
            handled = True
            if msg.is_error_frame or (
                    self._wanted is not None and (msg.arbitration_id, msg.is_extended_id) not in self._wanted):
                continue
            self.received += 1
            self._on_frame(to_frame(msg))

    def close(self) -> None:
        self.bus.shutdown()
