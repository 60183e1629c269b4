"""The records (specs, presets, frames) keep the value semantics they had as dataclasses."""

from __future__ import annotations

import copy
import pickle

import pytest

from canhil.bus.canfd import FdFrame
from canhil.bus.frame import Frame
from canhil.bus.presets import get_preset
from canhil.bus.units import BitTiming
from canhil.codec.messages import Contract
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec
from canhil.errors import InputError
from canhil.record import Frozen
from canhil.secure.attacks import AttackSpec
from canhil.secure.secoc import SecOCProfile
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.params import VehicleParams

FROZEN = [
    Frame(0x123, b"\x01\x02"), Frame(0x1F334455, b"", extended=True, remote=True, dlc=3), FdFrame(0x10, bytes(12)),
    get_preset("loaded"), VehicleParams(), get_manoeuvre("dlc"), AttackSpec.parse("injection:2-3:steer=0.01,seed=4"),
    SecOCProfile(), BitTiming(500_000, 2_000_000),
]


@pytest.mark.parametrize("record", FROZEN, ids=lambda r: type(r).__name__)
def test_a_frozen_record_is_a_value_that_copies_through_its_checks_and_cannot_change(record: Frozen) -> None:
    assert pickle.loads(pickle.dumps(record)) == record and copy.deepcopy(record) == record
    assert copy.copy(record) == record and hash(copy.copy(record)) == hash(record)
    assert record.replace() == record and record.replace() is not record
    assert repr(record).startswith(f"{type(record).__name__}({record._fields[0]}=")
    name = record._fields[0]
    with pytest.raises(AttributeError, match="immutable"):
        setattr(record, name, getattr(record, name))
    with pytest.raises(AttributeError, match="immutable"):
        delattr(record, name)
    with pytest.raises(TypeError, match="no field.*bogus"):
        record.replace(bogus=1)


def test_equality_needs_the_same_type_and_the_compared_fields() -> None:
    # a remote classical frame and an FD frame with the same field values are different frames
    assert Frame(0x10, b"", remote=True, dlc=0) != FdFrame(0x10, b"", brs=True, esi=False)
    assert Frame(0x10, b"\x01") != (0x10, b"\x01", False, False, 1)
    assert {Frame(0x10, b"\x01"): 1}[Frame(0x10, bytearray(b"\x01"))] == 1  # data normalised to bytes
    loaded = get_preset("loaded")
    assert loaded.replace(source="elsewhere.toml") == loaded  # where a preset was read is not compared
    assert loaded.replace(seed=loaded.seed + 1) != loaded


def test_replace_checks_the_copy_like_a_new_record() -> None:
    with pytest.raises(InputError, match="bitrate"):
        get_preset("loaded").replace(bitrate=0)
    with pytest.raises(InputError, match="at most 8 data bytes"):
        Frame(0x10, b"\x01").replace(data=bytes(9))
    with pytest.raises(InputError, match="'mu' must be positive"):
        get_manoeuvre("dlc").replace(mu=0.0)
    with pytest.raises(InputError, match="acceptance window"):
        SecOCProfile().replace(window=0)
    slow = get_manoeuvre("dlc").replace(vx=20.0)
    assert slow.vx == 20.0 and slow.segment_rows == get_manoeuvre("dlc").segment_rows
    assert "segment_rows" not in repr(slow)  # derived, not a field


def test_specs_are_mutable_records_with_their_own_defaults() -> None:
    a = VehicleSpec(get_manoeuvre("dlc"), get_preset("ideal"))
    b = VehicleSpec(get_manoeuvre("dlc"), get_preset("ideal"))
    assert a.params == VehicleParams() and a.faults is not b.faults  # one fault plan per spec, as before
    a.record = True
    assert a.replace(record=False).record is False and a.record is True
    with pytest.raises(TypeError):
        hash(a)
    with pytest.raises(InputError, match="either a controller file or a controller object"):
        ControllerSpec()
    controller = ControllerSpec(controller=load_controller(default_controller_path("hinf")))
    assert controller.offset_s == 0.001 and controller.replace(offset_s=0.004).offset_s == 0.004
    contract = Contract.load()
    assert copy.copy(contract) == contract and contract.names == ("VDM_Sensors", "VDM_Chassis", "LCC_Command")
