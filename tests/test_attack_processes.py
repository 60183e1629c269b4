"""An attacker ECU on the wall clock beside the vehicle and the controller (three threads, python-can virtual).

The same three runners ``canhil run --attack`` starts as processes. What is asserted is the security outcome,
which does not depend on how late a busy host ran the events: with E2E only, forged commands are used by the
vehicle (told apart from the controller's by the payload counts); with SecOC, every frame the attacker sent is
rejected and none is used.
"""

from __future__ import annotations

import threading
import time

import pytest

from canhil.bus.presets import get_preset
from canhil.cli._ecu_args import summary_text
from canhil.clock import RealTimeClock, ns
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.attacker import AttackerSpec, attribute_commands
from canhil.ecu.realtime_runner import run_realtime
from canhil.ecu.runner import ControllerSpec, VehicleSpec
from canhil.secure.attacks import ATTACKER, CONTROLLER, AttackSpec
from canhil.secure.keys import load_key_file
from canhil.vehicle.manoeuvres import get_manoeuvre

TIME_SCALE = 2.0
LATENESS_S = 1.0  # the outcome asserted here does not depend on timing: only a stalled host stops the run
ATTACK = "injection:0.3-1.0:steer=0.03,seed=7"


def run_three(secoc=None) -> tuple[dict, dict, dict]:
    vehicle = VehicleSpec(scenario=get_manoeuvre("slc"), preset=get_preset("ideal"), duration_s=1.5,
                          secoc=secoc, payload_counts=True)
    controller = ControllerSpec(controller=load_controller(default_controller_path("hinf")), secoc=secoc,
                                payload_counts=True)
    channel = f"canhil-attack-{time.monotonic_ns()}"
    origin = time.perf_counter_ns() + 300_000_000
    stop = threading.Event()
    out: dict[str, dict] = {}

    def clock(origin_ns=None) -> RealTimeClock:
        return RealTimeClock(TIME_SCALE, origin_ns=origin_ns, max_lateness_ns=ns(LATENESS_S))

    threads = [
        threading.Thread(target=lambda: out.update(controller=run_realtime(controller, "virtual", channel,
                                                                           stop=stop, clock=clock(origin)))),
        threading.Thread(target=lambda: out.update(attacker=run_realtime(AttackerSpec(AttackSpec.parse(ATTACK)),
                                                                         "virtual", channel, stop=stop,
                                                                         clock=clock()))),
    ]
    for th in threads:
        th.start()
    try:
        out["vehicle"] = run_realtime(vehicle, "virtual", channel, stop=threading.Event(), clock=clock(origin))
    finally:
        stop.set()
        for th in threads:
            th.join(30)
    return out["vehicle"], out["controller"], out["attacker"]


@pytest.mark.slow
def test_with_e2e_only_forged_commands_from_another_ecu_steer_the_car():
    vehicle, controller, attacker = run_three()
    assert attacker["loop_seen_at_s"] is not None and attacker["frames_sent"] > 20
    used = attribute_commands(vehicle, controller)
    assert "used_payloads" not in vehicle and "sent_payloads" not in controller
    # E2E takes a forged frame for the next command when it arrives before the controller's next one, which on
    # a loaded host is not every time: some, not how many
    assert 0 < used[ATTACKER] <= attacker["frames_sent"]
    assert used[CONTROLLER] > 0 and used[CONTROLLER] + used[ATTACKER] == vehicle["commands_applied"]
    errors = vehicle["e2e_errors"]["LCC_Command"]
    assert errors["REPEATED"] > 0  # the controller's frame after a forgery that was used, or a late forgery
    assert f"E2E errors {sum(errors.values())}," in summary_text(vehicle)  # as canhil vehicle prints it


@pytest.mark.slow
def test_with_secoc_every_frame_of_the_attacker_ecu_is_rejected_and_none_used(tmp_path):
    keys = tmp_path / "keys.toml"
    keys.write_text('LCC_Command = "2b7e151628aed2a6abf7158809cf4f3c"\n')
    vehicle, controller, attacker = run_three(load_key_file(keys))
    assert attacker["frames_sent"] > 20
    assert attribute_commands(vehicle, controller) == {CONTROLLER: vehicle["commands_applied"], ATTACKER: 0}
    assert sum(vehicle["secoc"]["rejected"].values()) == attacker["frames_sent"]
    assert vehicle["commands_applied"] > 50


@pytest.mark.parametrize("attack, says", [
    ("busoff:1-2", "bus-off attack is not built for an attacker process"),
    ("injection:2-1", "needs 0 <= START < END"),
    ("sniff:1-2", "attack kind 'sniff' unknown"),
])
def test_canhil_run_refuses_an_attack_it_cannot_run_before_starting_any_process(capsys, attack, says):
    from canhil.cli import main

    assert main(["run", "--interface", "socketcan", "--channel", "vcan-none", "--attack", attack]) == 1
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1 and "Traceback" not in err


def test_canhil_run_refuses_a_key_file_that_is_not_there_before_starting_any_process(capsys, tmp_path):
    from canhil.cli import main

    missing = tmp_path / "keys.toml"
    assert main(["run", "--interface", "socketcan", "--channel", "vcan-none", "--secoc", str(missing)]) == 1
    err = capsys.readouterr().err
    assert str(missing) in err and err.count("\n") == 1


def test_an_attacker_on_a_channel_without_the_loop_gives_up_with_one_line_of_error():
    """``canhil attack run`` on a channel where no command steers the car stops after its wait (default 10 s)
    with an error saying so, instead of listening for ever."""
    import subprocess
    import sys

    from canhil.cli import build_parser
    from canhil.errors import SilentBusError

    argv = ["attack", "run", "injection:0-1", "--interface", "virtual", "--channel", "canhil-silent"]
    assert build_parser().parse_args(argv).wait == 10.0
    started = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "canhil", *argv, "--wait", "0.3"], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 1 and p.stderr.count("\n") == 1, p.stderr
    assert "no LCC_Command that steers the car" in p.stderr and "virtual channel canhil-silent within 0.3 s" \
        in p.stderr
    assert time.monotonic() - started < 30
    with pytest.raises(SilentBusError):
        run_realtime(AttackerSpec(AttackSpec.parse("flood:0-1"), wait_s=0.2), "virtual", "canhil-silent-2")
