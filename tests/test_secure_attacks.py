"""Attacks on the emulated loop: what they do with E2E only, and that SecOC lets none of them steer the car."""

from __future__ import annotations

from fractions import Fraction

import pytest

from canhil.bus.presets import get_preset
from canhil.bus.rta import MessageSpec, analyze
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.errors import InputError
from canhil.paper.attacks import run_attacks
from canhil.secure.attacks import AttackSpec, flood_spec
from canhil.secure.keys import load_key_file
from canhil.vehicle.manoeuvres import get_manoeuvre

TIMEOUT_S = 0.05  # the vehicle's command timeout
TICK_S = 0.001  # its watchdog runs every millisecond
ATTACKS = ["injection:1.5-2", "replay:1.5-2", "flood:1.5-2", "busoff:1.5-2"]


def specs(duration: float = 2.6) -> tuple[VehicleSpec, ControllerSpec]:
    vehicle = VehicleSpec(get_manoeuvre("slc"), get_preset("ideal"), duration_s=duration,
                          command_timeout_s=TIMEOUT_S)
    return vehicle, ControllerSpec(load_controller(default_controller_path("hinf")))


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    keys = tmp_path_factory.mktemp("keys") / "keys.toml"
    keys.write_text('LCC_Command = "000102030405060708090a0b0c0d0e0f"\n')
    vehicle, controller = specs()
    result = run_attacks(vehicle, controller, [AttackSpec.parse(a) for a in ATTACKS], key_file=load_key_file(keys))
    return {(o.attack.split(":")[0], o.defence): o for o in result}


@pytest.mark.slow
def test_injection_with_e2e_only_steers_the_car_and_with_secoc_never(outcomes):
    e2e, secoc = outcomes["injection", "E2E"], outcomes["injection", "E2E+SecOC"]
    assert e2e.used >= 45 and e2e.used == e2e.sent  # every forgery taken: valid CRC, sniffed counter + 1
    assert e2e.caused_deg_s > 5.0  # the forged steering angle pulls the yaw rate off r_d
    assert e2e.fallback_after_s is None  # E2E sees nothing wrong: no fallback at all
    assert secoc.sent == e2e.sent and secoc.used == 0
    assert secoc.rejected == {"secoc_mac": secoc.sent}
    assert abs(secoc.caused_deg_s) < 0.05 and secoc.fallback_after_s is None


@pytest.mark.slow
def test_replay_with_e2e_only_is_used_and_with_secoc_rejected_as_stale(outcomes):
    e2e, secoc = outcomes["replay", "E2E"], outcomes["replay", "E2E+SecOC"]
    assert e2e.used > 0.8 * e2e.sent
    assert secoc.used == 0 and secoc.rejected == {"secoc_stale": secoc.sent}
    assert abs(secoc.caused_deg_s) < 0.05


@pytest.mark.slow
def test_a_full_flood_starves_the_commands_and_the_vehicle_falls_back_within_its_timeout(outcomes):
    for defence in ("E2E", "E2E+SecOC"):
        o = outcomes["flood", defence]
        assert o.used == 0 and o.fallback_after_s is not None
        assert o.fallback_after_s <= TIMEOUT_S + 0.01 + 2 * TICK_S  # last command up to one period before
        assert o.command_response_max_s > 0.4  # held back for the whole attack
        assert o.resumed_after_s is not None


@pytest.mark.slow
def test_bus_off_attack_drives_the_controller_bus_off_and_back_and_the_vehicle_resumes(outcomes):
    for defence in ("E2E", "E2E+SecOC"):
        o = outcomes["busoff", defence]
        assert o.bus_offs >= 45  # every command in the attack: 32 aimed errors, bus-off, recovery, again
        assert o.fallback_after_s is not None and o.fallback_after_s <= TIMEOUT_S + 0.01 + 2 * TICK_S
        assert o.resumed_after_s is not None and o.resumed_after_s < 0.1  # SecOC resynchronises its freshness


@pytest.mark.slow
def test_a_partial_flood_raises_the_command_response_as_the_analysis_predicts():
    vehicle, controller = specs(duration=2.0)
    flood = AttackSpec.parse("flood:0.5-1.5:load=0.6")
    base = simulate(vehicle, controller).summary["response_s"]["LCC_Command"]["max_s"]
    hit = simulate(vehicle.replace(attacks=(flood,)), controller).summary
    measured = hit["response_s"]["LCC_Command"]["max_s"]
    db = load_database(default_dbc_path())
    contract = Contract.from_database(db)
    # Only the flood contends with the command: the vehicle's frames are queued 1 ms earlier (the controller's
    # phase) and long gone. The analysis of {flood, command} is then what the run must reach.
    cmd = contract.command
    pair = [flood_spec(flood, vehicle.preset.bitrate), MessageSpec(cmd.name, cmd.frame_id, False, cmd.length, 0.01)]
    predicted = analyze(pair, vehicle.preset.bitrate).results[-1].wcrt_s  # 135 flood + 135 command bits
    assert predicted == Fraction(270, 1_000_000)
    assert base < 0.9 * predicted <= measured <= predicted
    assert hit["fallback_events"]["vehicle"] == 0


@pytest.mark.parametrize(
    "text, says",
    [
        ("injection", "expected KIND:START-END"),
        ("jam:1-2", "unknown"),
        ("flood:2-1", "START < END"),
        ("flood:1-2:load=1.5", "load"),
        ("injection:1-2:speed=3", "unknown option 'speed'"),
        ("injection:1-2:steer=abc", "not a number"),
    ],
)
def test_bad_attack_specs_are_one_line_input_errors(text, says):
    with pytest.raises(InputError, match=says):
        AttackSpec.parse(text)


def test_attack_spec_options():
    spec = AttackSpec.parse("injection:2-3.5:steer=-0.01,rate=50,seed=7")
    assert (spec.kind, spec.start_s, spec.end_s, spec.steer, spec.rate, spec.seed) == ("injection", 2, 3.5, -0.01,
                                                                                       50, 7)
    assert spec.label() == "injection:2-3.5"


KEY_HEX = "2b7e151628aed2a6abf7158809cf4f3c"


def _sim(*argv: str) -> int:
    from canhil.cli import main

    return main(["sim", "--bus", "ideal", "--scenario", "step", *argv])


@pytest.mark.slow
def test_sim_with_secoc_and_an_attack_keeps_the_key_out_of_summary_and_trace(tmp_path, capsys):
    keys = tmp_path / "keys.toml"
    keys.write_text(f'LCC_Command = "{KEY_HEX}"\n')
    keys.chmod(0o600)
    trace, summary = tmp_path / "wire.log", tmp_path / "summary.json"
    code = _sim("--duration", "1.4", "--secoc", str(keys), "--attack", "injection:1.1-1.3", "--trace", str(trace),
                "--summary", str(summary), "--json")
    out = capsys.readouterr().out
    assert code == 0
    import json

    s = json.loads(out)
    assert s["commands_used_by_sender"] == {"LCC": s["commands_applied"]}  # no forged command used
    assert s["secoc"]["rejected"]["mac"] == s["attacks"][0]["frames_sent"] == 20
    wire = trace.read_text()
    assert "1A1##1" in wire  # the secured command is a CAN FD frame with BRS on the wire
    for text in (out, wire, summary.read_text()):
        assert KEY_HEX not in text.lower() and KEY_HEX[:8] not in text.lower()


@pytest.mark.parametrize(
    "content, says",
    [(None, "does not exist"), ("LCC_Command = 12\n", "must be a string"), ("VDM_Sensors = \"" + KEY_HEX + "\"\n",
                                                                              "no key for LCC_Command")],
)
def test_sim_with_a_bad_key_file_is_a_one_line_error(tmp_path, capsys, content, says):
    keys = tmp_path / "keys.toml"
    if content is not None:
        keys.write_text(content)
        keys.chmod(0o600)
    assert _sim("--duration", "0.1", "--secoc", str(keys)) == 1
    err = capsys.readouterr().err
    assert says in err and str(keys) in err and err.count("\n") == 1 and KEY_HEX not in err


def test_the_attacker_as_a_process_of_its_own_forges_each_command_it_sniffs():
    import threading
    import time

    import can

    from canhil.ecu.attacker import AttackerSpec
    from canhil.ecu.realtime_runner import run_realtime

    contract = Contract.from_database(load_database(default_dbc_path()))
    cmd = contract.command
    channel = f"canhil-attack-{time.monotonic_ns()}"
    ready = threading.Event()
    result: dict = {}
    spec = AttackerSpec(AttackSpec.parse("injection:0.1-0.45:steer=0.02"))
    worker = threading.Thread(target=lambda: result.update(run_realtime(spec, "virtual", channel,
                                                                        on_ready=ready.set)))
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        worker.start()
        assert ready.wait(5)
        values = {"FyfDemand": 100.0, "SteerAngleCmd": 0.0, "EchoSampleTime": 0, "CtrlStatus": 1}
        forged = []
        for i in range(500):  # until the attacker ends by itself at END (a busy host makes that later)
            if not worker.is_alive():
                break
            bus.send(can.Message(arbitration_id=cmd.frame_id, is_extended_id=False,
                                 data=cmd.encode(values, counter=i % 15)))
            deadline = time.monotonic() + 0.01
            while (msg := bus.recv(max(0.0, deadline - time.monotonic()))) is not None:
                forged.append((i, msg))
        worker.join(5)
        while (msg := bus.recv(0.1)) is not None:  # sent late on a busy host: after the last window
            forged.append((None, msg))
    finally:
        bus.shutdown()
    assert not worker.is_alive() and result["frames_sent"] == len(forged) >= 5, result
    # it answers each command it sniffs inside its window: how many windows fit depends on the host's pace
    answered = [i for i, _ in forged if i is not None]
    assert len(forged) >= 0.8 * (max(answered) - min(answered) + 1), (answered, result)
    assert result["role"] == "attacker" and result["lateness_s"]["bound_s"] is None
    assert 0 <= result["loop_seen_at_s"] < 5  # START/END counted from the first command that steers
    for i, msg in forged:
        data = bytes(msg.data)
        assert cmd.verify(data) is None  # a valid E2E CRC
        assert i is None or data[1] & 0x0F in ((i + 1) % 15, i % 15)  # the sniffed counter + 1 (or one late)
        assert cmd.decode(data)["SteerAngleCmd"] == pytest.approx(0.02)


def test_the_bus_off_attack_is_not_built_for_a_transport():
    from canhil.ecu.attacker import AttackerSpec
    from canhil.ecu.realtime_runner import run_realtime
    from canhil.errors import NotBuiltError

    with pytest.raises(NotBuiltError, match="not built for an attacker process.*use the emulated bus"):
        run_realtime(AttackerSpec(AttackSpec.parse("busoff:0-0.1")), "virtual", "canhil-attack-busoff")
