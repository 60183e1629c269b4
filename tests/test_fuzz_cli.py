"""Fuzzing the command line: edge values for every numeric option, random bytes and mutations as every input
file. Whatever the input, canhil answers with a result or one line of error and a non-zero status: never a
traceback, a hang or unbounded memory.

The commands run in this process (``canhil.cli.main``) for speed; an exception escaping ``main`` is the
traceback a user would see. The cases that once hung or ate memory run as subprocesses with a time limit and
an address-space limit. Examples are fixed in number and derandomized, so a run is reproducible and short.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canhil.cli import build_parser, main
from canhil.cli._common import subparsers
from canhil.codec.dbc import default_dbc_path
from canhil.control.law import default_controller_path

DBC = default_dbc_path()
CONTROLLER = default_controller_path("lqr")
FUZZ = settings(max_examples=40, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

EDGE_TEXT = ["nan", "NaN", "inf", "-inf", "0", "-0", "-1", "1e-300", "5e-324", "1e300", "1e30", "1e-9", "1e9",
             "1.7976931348623157e308", "", " ", "0x10", "1_000", "abc", "1e", "9" * 400, "-1e-300", "1e-6", "1"]
numbers = st.one_of(st.sampled_from(EDGE_TEXT), st.floats().map(repr), st.integers(-(2**70), 2**70).map(str))

# (what the option belongs to, the option, the least costly command line it can join)
SIM = ["sim", "--bus", "ideal", "--duration", "0.05"]
VEHICLE = ["vehicle", "--interface", "virtual", "--channel", "canhil-fuzz", "--bus", "ideal", "--duration", "0.05"]
CONTROLLER_RT = ["controller", "--interface", "virtual", "--channel", "canhil-fuzz", "--law", "lqr",
                 "--duration", "0.05"]
LOG = "{log}"  # a short candump log of the loop, written once per test run
RUN = ["run", "--interface", "socketcan", "--channel", "vcan0"]
ATTACK_RUN = ["attack", "run", "injection:0-1", "--interface", "socketcan", "--channel", "vcan0"]
SIMULATE = ["bus", "simulate", str(DBC), "--bitrate", "500000", "--duration", "0.05"]
OPTIONS = [
    (SIM, "--duration"), (SIM, "--period"), (SIM, "--offset"), (SIM, "--mu"),
    (VEHICLE, "--time-scale"), (VEHICLE, "--max-lateness"), (VEHICLE, "--duration"),
    (CONTROLLER_RT, "--period"), (CONTROLLER_RT, "--duration"),
    (SIMULATE, "--bitrate"), (SIMULATE, "--duration"), (SIMULATE, "--load-window"), (SIMULATE, "--jitter-us"),
    (SIMULATE, "--bit-error-rate"), (SIMULATE, "--seed"),
    (["bus", "analyze", str(DBC), "--bitrate", "500000"], "--bitrate"),
    (["bus", "analyze", str(DBC), "--bitrate", "500000"], "--jitter-us"),
    (["synth", "--law", "lqr"], "--u-max"), (["synth", "--law", "lqr"], "--tau-max"),
    (["synth", "--law", "lqr"], "--rho"), (["paper", "--quick"], "--jobs"),
    (VEHICLE, "--mu"), (CONTROLLER_RT, "--time-scale"), (CONTROLLER_RT, "--max-lateness"),
    (CONTROLLER_RT, "--offset"),
    *((RUN, name) for name in ("--time-scale", "--max-lateness", "--mu", "--duration", "--period", "--offset")),
    (["bus", "analyze", str(DBC), "--bitrate", "500000"], "--sporadic-ms"),
    (["trace", "review", LOG], "--bitrate"), (["trace", "review", LOG], "--window"),
    (["trace", "review", LOG], "--data-bitrate"), (SIMULATE, "--data-bitrate"),
    *((ATTACK_RUN, name) for name in ("--bitrate", "--time-scale", "--max-lateness", "--wait")),
    (["codesign"], "--safety"), (["codesign"], "--bitrate"), (["codesign"], "--sensor-period"),
    (["codesign"], "--controller-period"), (["codesign"], "--sensor-id"), (["codesign"], "--command-id"),
    (["sweep"], "--samples"), (["sweep"], "--seed"), (["sweep"], "--duration"), (["sweep"], "--workers"),
    (SIM, "--tracking-factor"), (VEHICLE, "--tracking-factor"), (VEHICLE, "--u-max"), (RUN, "--tracking-factor"),
    (SIM, "--view-speed"), (SIM, "--view-linger"), (VEHICLE, "--view-linger"), (VEHICLE, "--view-bound"),
    (RUN, "--view-linger"), (["trace", "view", LOG], "--view-speed"), (["trace", "view", LOG], "--view-linger"),
    (["trace", "view", LOG], "--bitrate"), (["trace", "view", LOG], "--window"),
    (["trace", "view", LOG], "--data-bitrate"),
]


def invoke(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse: a bad option value
        rc = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return rc, out, err


def assert_clean(rc: int, err: str) -> None:
    """Success, or one line of error naming the command and a non-zero status."""
    assert rc in (0, 1, 2), rc
    if rc:
        assert err.startswith("canhil") and err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in err


def _parse(argv: list[str]) -> argparse.Namespace | None:
    try:
        return build_parser().parse_args(argv)
    except SystemExit:
        return None


def _cheap(args: argparse.Namespace) -> bool:
    """A command line that is valid and also quick to run (the fuzz must not start a day-long simulation)."""
    cmd = args.command
    if cmd in ("synth", "paper", "run", "codesign", "sweep", "attack"):
        return False  # minutes of design or runs, or a real interface: their values are checked at parse
    if getattr(args, "view", None) is not None:
        return False  # a live view serves until Ctrl-C or --view-linger: its values are checked at parse
    duration = getattr(args, "duration", None) or 0.05
    return duration <= 0.2 and duration * getattr(args, "time_scale", 1.0) <= 0.5


@pytest.fixture(scope="module")
def loop_log(tmp_path_factory: pytest.TempPathFactory) -> str:
    path = tmp_path_factory.mktemp("log") / "loop.log"
    assert main([*SIM, "--trace", str(path)]) == 0
    return str(path)


def test_every_numeric_option_of_every_subcommand_is_on_a_range_and_fuzzed():
    """No option takes a bare int or float; every option that takes a number is one of the fuzzed ones."""
    fuzzed = {(base[0], name) for base, name in OPTIONS}
    for command, parser in subparsers(build_parser()):
        for action in parser._actions:
            assert action.type not in (int, float), f"canhil {command} {action.option_strings[0]}: no range"
            if action.option_strings and _takes_a_number(action):
                assert (command.split()[0], action.option_strings[-1]) in fuzzed, \
                    f"canhil {command} {action.option_strings[-1]} is not fuzzed"


def _takes_a_number(action: argparse.Action) -> bool:
    for text in ("1", "500000"):
        try:
            if isinstance(action.type(text), (int, float)):  # type: ignore[misc]
                return True
        except (argparse.ArgumentTypeError, ValueError, TypeError):
            pass
    return False


@FUZZ
@given(option=st.sampled_from(OPTIONS), value=numbers)
def test_every_numeric_option_is_checked_where_it_is_parsed(capsys, loop_log, option, value):
    base, name = option
    argv = [a.replace(LOG, loop_log) for a in base] + [f"{name}={value}"]
    args = _parse(argv)
    capsys.readouterr()
    if args is not None:  # accepted: a finite value in a range that means something
        parsed = getattr(args, name.lstrip("-").replace("-", "_"))
        assert isinstance(parsed, (int, float)) and math.isfinite(parsed) and parsed >= 0
        if not _cheap(args):
            return
    rc, _, err = invoke(argv, capsys)
    assert_clean(rc, err)
    if args is None:
        assert rc == 2 and name in err


# -- files -----------------------------------------------------------------------------------------------------
def _mutate(data: bytes, edits: list[tuple[int, int, bytes]]) -> bytes:
    """Replace, delete or insert bytes at positions: the mutations a file fuzzer makes."""
    out = bytearray(data)
    for pos, cut, insert in edits:
        at = pos % (len(out) + 1)
        out[at:at + cut] = insert
    return bytes(out)


edits = st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(0, 40), st.binary(max_size=12)), max_size=6)
file_bytes = st.one_of(st.binary(max_size=2000), st.just(b""), st.just(b"\xff\xfe\x00"))


def _json_leaf() -> st.SearchStrategy:
    return st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.text(max_size=8),
                     st.sampled_from([1e308, -1e308, 0.0, -1.0, 1e-300, 2**63]), st.lists(st.integers(), max_size=4))


@FUZZ
@given(data=st.one_of(file_bytes, edits.map(lambda e: _mutate(DBC.read_bytes(), e))))
def test_a_dbc_of_random_or_mutated_bytes_is_read_or_refused_in_one_line(capsys, tmp_path_factory, data):
    path = tmp_path_factory.mktemp("dbc") / "net.txt"  # not .dbc: the format is not guessed from the suffix
    path.write_bytes(data)
    rc, _, err = invoke(["bus", "analyze", str(path), "--bitrate", "500000"], capsys)
    assert_clean(rc, err)
    if rc == 1:
        assert str(path) in err


@FUZZ
@given(data=st.one_of(file_bytes, edits.map(lambda e: _mutate(DBC.read_bytes(), e))))
def test_the_whole_loop_on_a_mutated_dbc_runs_or_is_refused_in_one_line(capsys, tmp_path_factory, data):
    path = tmp_path_factory.mktemp("dbc") / "net.dbc"
    path.write_bytes(data)
    rc, _, err = invoke([*SIM, "--dbc", str(path)], capsys)
    assert_clean(rc, err)


@FUZZ
@given(key=st.sampled_from(sorted(json.loads(CONTROLLER.read_text())) + ["format", "extra"]),
       value=_json_leaf(), raw=st.one_of(st.none(), file_bytes))
def test_a_controller_file_with_a_wrong_field_or_random_bytes_is_refused_in_one_line(capsys, tmp_path_factory,
                                                                                    key, value, raw):
    path = tmp_path_factory.mktemp("ctl") / "c.json"
    if raw is None:
        doc = json.loads(CONTROLLER.read_text())
        doc[key] = value
        path.write_text(json.dumps(doc))
    else:
        path.write_bytes(raw)
    rc, _, err = invoke([*SIM, "--controller", str(path)], capsys)
    assert_clean(rc, err)
    if raw is not None:
        assert rc == 1 and str(path) in err


presets_keys = st.sampled_from(["bitrate", "restbus", "restbus_nodes", "phasing", "seed", "payload", "jitter_us",
                                "bit_error_rate", "description", "nosuch"])
toml_values = st.one_of(st.sampled_from(["0", "-1", "1e300", "nan", "inf", "10000", "8000000", "8000001", "true",
                                         '"x"', "[]", '["NOSUCH"]', '["ESC"]', "{}", "1.5", "0.99", '"random"']),
                        st.integers(-(2**70), 2**70).map(str))


@FUZZ
@given(fields=st.dictionaries(presets_keys, toml_values, max_size=4), raw=st.one_of(st.none(), file_bytes))
def test_a_presets_file_with_wrong_values_or_random_bytes_is_refused_in_one_line(capsys, tmp_path_factory,
                                                                                fields, raw):
    path = tmp_path_factory.mktemp("presets") / "p.toml"
    if raw is None:
        body = {"bitrate": "500000", "restbus": "true", **fields}
        path.write_text("[mine]\n" + "".join(f"{k} = {v}\n" for k, v in body.items()))
    else:
        path.write_bytes(raw)
    rc, _, err = invoke(["sim", "--presets", str(path), "--bus", "mine", "--duration", "0.05"], capsys)
    assert_clean(rc, err)


@FUZZ
@given(text=st.one_of(st.text(max_size=30), st.from_regex(r"[0-9A-Fa-f]{1,9}#[0-9A-Fa-fR.]{0,20}", fullmatch=True)))
def test_bus_frame_reads_or_refuses_any_frame_text(capsys, text):
    rc, _, err = invoke(["bus", "frame", "--", text], capsys)
    assert_clean(rc, err)


# -- the cases that once hung or grew without bound, in subprocesses with limits --------------------------------
LIMIT_BYTES = 2 << 30
HANGS = [
    ["vehicle", "--interface", "virtual", "--channel", "canhil-fuzz-hang", "--time-scale", "0.01", "--duration",
     "0.2"],
    ["sim", "--period", "1e-9"],
    ["sim", "--duration", "1e300"],
    ["sim", "--offset", "nan"],
    ["bus", "simulate", str(DBC), "--bitrate", "500000", "--duration", "1", "--load-window", "1e-300"],
    ["bus", "simulate", str(DBC), "--bitrate", "1e30", "--duration", "1"],
    ["bus", "simulate", str(DBC), "--bitrate", "500000", "--duration", "1", "--jitter-us", "1e300"],
    ["bus", "simulate", str(DBC), "--bitrate", "500000", "--duration", "1", "--jitter-us", "999999"],
    ["synth", "--law", "lqr", "--u-max", "1e-300"],
    ["paper", "--quick", "--jobs", "1000"],
]


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (LIMIT_BYTES, LIMIT_BYTES))


def test_inputs_that_once_hung_end_promptly_with_one_line_in_bounded_memory():
    procs = [(argv, time.monotonic(), subprocess.Popen([sys.executable, "-m", "canhil", *argv],
                                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                                        text=True, preexec_fn=_limits)) for argv in HANGS]
    for argv, _, proc in procs:
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            pytest.fail(f"canhil {' '.join(argv)} did not end within 60 s")
        assert proc.returncode in (1, 2), (argv, err)
        assert err.count("\n") == 1 and "Traceback" not in err and "MemoryError" not in err, (argv, err)


def test_a_valid_dbc_named_txt_is_read_as_dbc(capsys, tmp_path):
    path = tmp_path / "net.txt"
    path.write_bytes(DBC.read_bytes())
    rc, out, err = invoke(["bus", "analyze", str(path), "--bitrate", "500000"], capsys)
    assert rc == 0 and "schedulable" in out, err


def test_outputs_are_checked_before_the_work_and_leave_no_temporary_file(capsys, tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    started = time.monotonic()
    rc, _, err = invoke(["synth", "--law", "lqr", "-o", str(folder)], capsys)
    assert rc == 1 and "is a directory" in err and time.monotonic() - started < 2  # no design was run
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    rc, _, err = invoke([*CONTROLLER_RT, "--summary", str(tmp_path / "no" / "s.json")], capsys)
    assert rc == 1 and "folder" in err and "does not exist" in err


def test_a_full_disk_on_stdout_is_one_line(tmp_path):
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "canhil", "bus", "frame", "123#11", "--json"], stdout=full,
                           stderr=subprocess.PIPE, text=True, timeout=60)
    assert p.returncode == 1 and p.stderr.count("\n") == 1 and "No space left" in p.stderr


def test_restbus_nodes_that_the_dbc_does_not_have_are_refused(capsys, tmp_path):
    presets = tmp_path / "p.toml"
    presets.write_text('[mine]\nbitrate = 500000\nrestbus = true\nrestbus_nodes = ["NOSUCH"]\n')
    rc, _, err = invoke(["sim", "--presets", str(presets), "--bus", "mine", "--duration", "0.05"], capsys)
    assert rc == 1 and "NOSUCH" in err and "not in the DBC" in err


def test_an_unknown_controller_format_is_refused(capsys, tmp_path):
    doc = json.loads(CONTROLLER.read_text())
    doc["format"] = "canhil-controller/99"
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    rc, _, err = invoke([*SIM, "--controller", str(path)], capsys)
    assert rc == 1 and "canhil-controller/99" in err and str(path) in err


def test_a_trace_that_cannot_be_written_is_named_once(capsys, tmp_path):
    path = tmp_path / "no" / "t.log"
    rc, _, err = invoke([*SIM, "--trace", str(path)], capsys)
    assert rc == 1 and err.count(str(path)) == 1


def test_the_vehicle_summary_names_no_unknown_law(capsys):
    rc, out, err = invoke([*VEHICLE, "--max-lateness", "0.25"], capsys)
    if rc == 1 and "real time fell behind" in err:
        pytest.skip(f"the host stalled the run: {err.strip()}")
    assert rc == 0 and "law ?" not in out and "VirtualBus" not in err
    assert "real time at scale 1: events late p50" in out

