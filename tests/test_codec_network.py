"""A DBC's network (the cantools-free copy the emulation reads) says what cantools' database says, runs the
same simulation, and is read back without importing cantools."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from canhil.bus.presets import get_preset
from canhil.codec import network
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract
from canhil.codec.network import Network, load_network
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.vehicle.manoeuvres import get_manoeuvre

CORPUS = Path(__file__).parent / "data" / "corpus" / "cantools"


@pytest.fixture
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv("CANHIL_CACHE_DIR", str(folder))
    return folder


def facts(db) -> list:
    """What the emulation reads of a database, from cantools' objects or the network's alike."""
    out = [sorted(n.name for n in db.nodes)]
    definitions = db.dbc.attribute_definitions if db.dbc is not None else {}
    out.append(sorted((k, d.default_value) for k, d in definitions.items()))
    for m in db.messages:
        attrs = sorted((k, a.value) for k, a in m.dbc.attributes.items()) if m.dbc is not None else None
        out.append((m.name, m.frame_id, m.is_extended_frame, bool(getattr(m, "is_fd", False)), m.length,
                    m.cycle_time, list(m.senders or ()), attrs))
        for s in m.signals:
            choices = {int(k): str(v) for k, v in s.choices.items()} if s.choices is not None else None
            out.append((s.name, s.start, s.length, s.byte_order, s.is_signed, s.is_float, s.scale, s.offset,
                        s.minimum, s.maximum, s.unit, choices, s.multiplexer_ids, s.is_multiplexer))
    return out


@pytest.mark.parametrize("name", ["canhil.dbc", "motohawk.dbc", "choices.dbc", "timing.dbc", "signed.dbc",
                                  "big-endian.sym", "signal_range.kcd"])
def test_the_network_says_what_cantools_says(cache_dir: Path, name: str) -> None:
    path = default_dbc_path() if name == "canhil.dbc" else CORPUS / name
    db = load_database(path)
    network = load_network(path)
    assert isinstance(network, Network)
    assert facts(network) == facts(db)
    assert load_network(path) == network  # the cached copy
    assert network.get_message_by_name(db.messages[0].name).name == db.messages[0].name
    with pytest.raises(KeyError):
        network.get_message_by_name("NoSuchMessage")


def test_a_message_only_cantools_decodes_keeps_the_cantools_database(cache_dir: Path) -> None:
    for name in ("floating_point.dbc", "multiplex.dbc", "abs.dbc"):
        assert type(load_network(CORPUS / name)) is type(load_database(CORPUS / name))


def test_the_contract_from_the_network_encodes_and_decodes_like_the_one_from_cantools(cache_dir: Path) -> None:
    a, b = Contract.from_database(load_database()), Contract.from_database(load_network())
    for x, y in zip((a.sensors, a.chassis, a.command), (b.sensors, b.chassis, b.command)):
        assert (x.name, x.frame_id, x.length, x.data_id, x.cycle_time_ms) == \
               (y.name, y.frame_id, y.length, y.data_id, y.cycle_time_ms)
        values = {s.name: s.minimum for s in x.signals}
        data = x.encode(values, counter=3)
        assert y.encode(values, counter=3) == data and y.decode(data) == x.decode(data)
    assert a.sample_time_wrap_ms == b.sample_time_wrap_ms


def test_a_simulation_over_the_network_is_the_one_over_the_cantools_database(
        cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    vehicle = VehicleSpec(scenario=get_manoeuvre("dlc"), preset=get_preset("loaded"), duration_s=1.0)
    controller = ControllerSpec(controller=load_controller(default_controller_path("hinf")))
    over_network = simulate(vehicle, controller).summary
    monkeypatch.setattr(network, "load_network", load_database)  # what open_network reads the DBC with
    assert simulate(vehicle, controller).summary == over_network


START = """
import sys
from canhil.cli import main
assert main(["sim", "--bus", "loaded", "--duration", "0.01"]) == 0
print(sorted(m for m in ("cantools", "can", "numpy") if m in sys.modules))
"""


def test_a_second_start_of_sim_imports_neither_cantools_nor_python_can(cache_dir: Path) -> None:
    env = {**os.environ, "CANHIL_CACHE_DIR": str(cache_dir)}

    def start() -> str:
        return subprocess.run([sys.executable, "-c", START], env=env, capture_output=True, text=True,
                              check=True).stdout.splitlines()[-1]

    assert "cantools" in start()  # the first start parses the DBC and verifies the controller file
    assert start() == "[]"


SIMULATE = ["bus", "simulate", str(default_dbc_path()), "--bitrate", "500000", "--duration", "1", "--phasing",
            "random", "--json"]


def test_bus_simulate_over_the_network_is_the_one_over_the_cantools_database(
        cache_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from canhil.cli import bus, main

    assert main(SIMULATE) == 0
    over_network = capsys.readouterr().out
    monkeypatch.setattr(bus, "load_network", load_database)
    assert main(SIMULATE) == 0
    assert capsys.readouterr().out == over_network


def test_a_second_start_of_bus_simulate_imports_neither_cantools_nor_python_can(cache_dir: Path) -> None:
    env = {**os.environ, "CANHIL_CACHE_DIR": str(cache_dir)}
    code = (f"import sys\nfrom canhil.cli import main\nassert main({SIMULATE!r}) == 0\n"
            "print(sorted(m for m in ('cantools', 'can') if m in sys.modules))")

    def start() -> str:
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                              check=True).stdout.splitlines()[-1]

    assert "cantools" in start()  # the first start parses the DBC
    assert start() == "[]"
