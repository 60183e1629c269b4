"""The one loop-delay routine: commands matched to the latest sensor sample they echo, within one wrap."""

from __future__ import annotations

import pytest

from canhil.codec.messages import CtrlStatus
from canhil.trace.loop_delay import LoopDelay, sample_instant


def test_a_command_is_matched_to_the_latest_sample_with_its_echo() -> None:
    loop: LoopDelay[int] = LoopDelay(256)
    loop.sensor(10, 10)
    loop.sensor(10, 266)  # the same SampleTime one wrap later replaces the old instant
    assert loop.command(10, 270) == 4
    assert loop.unmatched == 0


def test_unknown_echo_and_a_match_older_than_the_wrap_are_unmatched() -> None:
    loop: LoopDelay[int] = LoopDelay(256)
    loop.sensor(20, 20)
    assert loop.command(30, 40) is None  # no sensor frame with SampleTime 30
    assert loop.command(20, 20 + 256) is None  # one wrap later the echo names a newer, unseen sample
    assert loop.command(20, 10) is None  # a sample after the command cannot have produced it
    assert loop.unmatched == 3


def test_sample_instant_from_a_logged_sensor_frame() -> None:
    assert sample_instant(0.2603, 4, 256) == pytest.approx(0.260)  # 260 ms mod 256 = 4
    assert sample_instant(10.2603, 4, 256, offset=10.0) == pytest.approx(10.260)
    assert sample_instant(0.2603, 3, 256) == pytest.approx(0.259)


def test_only_active_and_saturated_commands_are_applied() -> None:
    assert {s for s in CtrlStatus if s.applied} == {CtrlStatus.ACTIVE, CtrlStatus.SATURATED}
    assert CtrlStatus.of(2) is CtrlStatus.SATURATED and CtrlStatus.of(9) is None
