"""The per-run measures on signals whose answer is known: saturation time and the loop delays read back from a
trace."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from canhil.codec.dbc import load_database
from canhil.codec.messages import Contract, CtrlStatus
from canhil.errors import FileAccessError, ParseError
from canhil.paper.measures import loop_delays_from_trace, time_at_saturation
from canhil.trace.candump import CandumpWriter

T = np.arange(0, 6001) / 1000.0


def test_time_at_saturation_counts_the_clamped_demand() -> None:
    demand = np.clip(2250.0 * np.sin(2 * np.pi * T / 6.0), -1125.0, 1125.0)
    # |sin| ≥ 1/2 for two thirds of each period
    assert time_at_saturation(T, demand, 1125.0, 0.1) == pytest.approx(4.0, abs=0.01)
    assert time_at_saturation(T, demand * 0.99, 1125.0, 0.1) == 0.0


@pytest.fixture(scope="module")
def contract() -> Contract:
    return Contract.from_database(load_database())


def _command(contract: Contract, status: str, echo: int, k: int) -> bytes:
    return contract.command.encode({"FyfDemand": 10.0, "SteerAngleCmd": 0.001, "EchoSampleTime": echo,
                                    "CtrlStatus": CtrlStatus[status]}, counter=k % 15)


def _sensors(contract: Contract, sample_ms: int, k: int) -> bytes:
    return contract.sensors.encode({"YawRate": 0.0, "LatAccel": 0.0, "VehSpeed": 20.0, "SteerWheelReq": 0.0,
                                    "SampleTime": sample_ms % contract.sample_time_wrap_ms}, counter=k % 15)


def test_loop_delays_from_a_trace(tmp_path: Path, contract: Contract) -> None:
    from canhil.bus.frame import Frame

    codec = contract.command
    path = tmp_path / "run.log"
    expected = []
    with CandumpWriter(path) as w:
        w.write(0.0001, Frame(contract.chassis.frame_id, bytes(8)))  # other frames are ignored
        for k in range(30):
            sample_ms = 10 * k + (250 if k >= 20 else 0)  # crosses the 256 ms wrap of SampleTime
            w.write(sample_ms / 1000 + 0.0003, Frame(contract.sensors.frame_id, _sensors(contract, sample_ms, k)))
            t_end = sample_ms / 1000 + 0.0042 + 0.0001 * (k % 3)
            status = "FALLBACK" if k == 5 else "ACTIVE"
            echo = (sample_ms if k != 9 else sample_ms + 1) % contract.sample_time_wrap_ms  # 9: no such sample
            data = _command(contract, status, echo, k)
            if k == 7:
                data = bytes([data[0] ^ 0xFF]) + data[1:]  # bad CRC: the vehicle would not apply it
            w.write(t_end, Frame(codec.frame_id, data))
            expected.append((k, t_end - sample_ms / 1000))
        w.write_error(0.5)
    delays = loop_delays_from_trace(path, contract, command_timeout_s=0.05)
    # the E2E receiver is VALID from the second good frame on; one bad CRC leaves it VALID but is not used
    counted = [d for k, d in expected if k not in (0, 5, 7, 9)]
    assert delays.size == len(counted)
    assert np.allclose(delays, counted, atol=1e-6)


def test_a_bad_line_in_the_trace_is_an_error_naming_it(tmp_path: Path, contract: Contract) -> None:
    path = tmp_path / "run.log"
    path.write_text("(0.010300) can0 1A0#0011\n(0.0104) can0 1A1#zz\n", encoding="ascii")
    with pytest.raises(ParseError, match=r"run.log:2: bad line"):
        loop_delays_from_trace(path, contract, command_timeout_s=0.05)


def test_missing_trace_is_a_clear_error(tmp_path: Path, contract: Contract) -> None:
    with pytest.raises(FileAccessError, match="absent.log"):
        loop_delays_from_trace(tmp_path / "absent.log", contract, command_timeout_s=0.05)
