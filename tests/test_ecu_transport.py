"""The in-process channel of virtual time hands a receiver what python-can's virtual interface would."""

from __future__ import annotations

import itertools

from canhil.bus.canfd import FdFrame
from canhil.bus.frame import Frame
from canhil.bus.presets import get_preset
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.ecu.transport import LocalChannel, Transport, open_bus
from canhil.vehicle.manoeuvres import get_manoeuvre

FRAMES = [
    Frame(0x123, b"\x01\x02"),
    Frame(0x7FF, bytes(range(8)), dlc=12),  # a raw DLC above 8: python-can hands on the length
    Frame(0x100, b"", remote=True, dlc=3),
    Frame(0x18FEF121, b"\x07", extended=True),
    Frame(0x123, b"", extended=True),  # same number, other format: filtered out
    FdFrame(0x0C0, bytes(range(12)), brs=False, esi=True),
    Frame(0x042, bytes(8)),  # not accepted
]
ACCEPTED = [(0x123, False), (0x7FF, False), (0x100, False), (0x18FEF121, True), (0x0C0, False)]

_channels = itertools.count()


def over_python_can() -> list:
    channel = f"canhil-test-transport-{next(_channels)}"
    got: list = []
    a, b = open_bus("virtual", channel), open_bus("virtual", channel)
    try:
        tx = Transport(a, lambda f: None, lambda: 0.0)
        rx = Transport(b, got.append, lambda: 0.0)
        rx.accept_only(ACCEPTED)
        for frame in FRAMES:
            tx.send(frame)
        assert rx.poll(0.0)
        assert not rx.poll(0.0)
    finally:
        a.shutdown()
        b.shutdown()
    return got


def test_local_channel_delivers_what_python_can_virtual_delivers():
    got: list = []
    sent: list = []
    channel = LocalChannel()
    tx = channel.join(lambda f: None, on_send=sent.append)
    rx = channel.join(got.append)
    rx.accept_only(ACCEPTED)
    assert not rx.poll(0.0)
    for frame in FRAMES:
        tx.send(frame)
    assert rx.poll(0.0) and not rx.poll(0.0)
    assert got == over_python_can()
    assert len(got) == 5 and got[1].dlc == 8 and got[2].dlc == 3
    assert sent == FRAMES and tx.sent == len(FRAMES) and rx.received == len(got)
    assert not tx.poll(0.0)  # a sender does not receive its own frames
    rx.close()
    tx.send(FRAMES[0])
    assert channel.members == [tx] and not got[5:]


def test_sim_over_python_can_virtual_is_the_same_run_as_over_the_in_process_channel(tmp_path):
    """``canhil sim --python-can``: the ECUs exchange the frames over python-can's virtual interface, and the
    run (summary, series and wire trace) is the one the in-process channel gives."""
    vehicle = VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("loaded"), duration_s=1.0)
    controller = ControllerSpec(controller=load_controller(default_controller_path("hinf")))
    local = simulate(vehicle.replace(trace=tmp_path / "local.log"), controller)
    over = simulate(vehicle.replace(trace=tmp_path / "python-can.log"), controller, python_can=True)
    assert over.summary == local.summary and local.summary["loop_delay_s"]["count"] > 50
    assert over.series == local.series
    assert (tmp_path / "python-can.log").read_bytes() == (tmp_path / "local.log").read_bytes()
