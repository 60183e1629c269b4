"""``--help`` tells the truth: every subcommand and action has a description, every option and positional a
help text without raw markup, and what the help promises (defaults, choices, exit status) is what the command
does. The parsers are walked, so a new subcommand or option is checked without being named here."""

from __future__ import annotations

import argparse
import json
import re

import pytest

from canhil.cli import _ecu_args, build_parser, main
from canhil.cli._common import subparsers

PARSER = build_parser()
PARSERS = [("canhil", PARSER)] + [(f"canhil {name}", p) for name, p in subparsers(PARSER)]
IDS = [name for name, _ in PARSERS]
# reStructuredText and Markdown that a terminal would print as it is
RAW_MARKUP = re.compile(r"``|:(?:func|class|meth|mod|attr|data|exc):|\*\*|^\.\. |`[^`]+`_", re.M)


def _arguments(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if not isinstance(a, (argparse._SubParsersAction, argparse._HelpAction))]


def _name(action: argparse.Action) -> str:
    return "/".join(action.option_strings) or action.dest


@pytest.mark.parametrize("name, parser", PARSERS, ids=IDS)
def test_every_command_has_a_description_and_every_argument_a_help_text(name, parser):
    assert parser.description and parser.description.strip(), f"{name}: no description"
    missing = [_name(a) for a in _arguments(parser) if not (a.help and a.help.strip())]
    assert not missing, f"{name}: no help text for {', '.join(missing)}"
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            bare = [c.dest for c in action._choices_actions if not (c.help and c.help.strip())]
            assert not bare, f"{name}: no help line for {', '.join(bare)}"


@pytest.mark.parametrize("name, parser", PARSERS, ids=IDS)
def test_help_has_no_raw_markup(name, parser):
    text = parser.format_help()
    assert not RAW_MARKUP.search(text), f"{name} --help prints markup: {RAW_MARKUP.search(text).group(0)!r}"


def _default_texts(default) -> set[str]:
    texts = {str(default)}
    if isinstance(default, float):
        texts.add(f"{default:g}")
    return texts


@pytest.mark.parametrize("name, parser", PARSERS, ids=IDS)
def test_every_default_the_command_uses_is_the_one_its_help_names(name, parser):
    for action in _arguments(parser):
        if action.help == argparse.SUPPRESS or isinstance(action, (argparse._StoreTrueAction,
                                                                   argparse._VersionAction)):
            continue
        default = action.default
        if default is None or default == [] or default is argparse.SUPPRESS:
            continue
        assert "default" in action.help and any(t in action.help for t in _default_texts(default)), \
            f"{name} {_name(action)}: the default is {default!r}, the help says {action.help!r}"


@pytest.mark.parametrize("name, parser", PARSERS, ids=IDS)
def test_choices_hidden_behind_a_metavar_are_listed_in_the_help(name, parser):
    for action in _arguments(parser):
        if action.choices and action.metavar and action.help != argparse.SUPPRESS:
            missing = [c for c in action.choices if str(c) not in action.help]
            assert not missing, f"{name} {_name(action)}: choices {missing} are not in its help"


def _option_help(command: str, option: str) -> str:
    parser = dict(PARSERS)[f"canhil {command}"]
    return next(a.help for a in parser._actions if option in a.option_strings)


def test_the_listed_laws_scenarios_and_fault_kinds_are_the_ones_accepted():
    from canhil.control.law import LAWS
    from canhil.ecu.faults import KINDS
    from canhil.vehicle.manoeuvres import MANOEUVRES

    for command in ("sim", "run", "vehicle", "controller"):
        assert all(law in _option_help(command, "--law") for law in LAWS)
    for command in ("sim", "run", "vehicle"):
        assert all(name in _option_help(command, "--scenario") for name in MANOEUVRES)
        assert all(kind in _option_help(command, "--vehicle-fault") for kind in KINDS)


def test_controller_needs_a_law_or_a_file_and_its_help_says_so(capsys):
    assert "default: hinf" not in _option_help("controller", "--law")
    assert "required" in _option_help("controller", "--law")
    with pytest.raises(SystemExit) as stop:
        main(["controller", "--interface", "socketcan", "--channel", "vcan0"])
    assert stop.value.code == 2
    assert "one of the arguments --controller --law --controller-py is required" in capsys.readouterr().err


def test_the_vehicle_without_a_law_knows_no_limit_and_its_help_says_so():
    assert "default: hinf" not in _option_help("vehicle", "--law")
    assert "unknown" in _option_help("vehicle", "--law")
    args = build_parser("vehicle").parse_args(["vehicle", "--interface", "socketcan", "--channel", "vcan0"])
    assert _ecu_args.vehicle_spec(args).u_max is None
    assert "unknown" in _ecu_args._limit({"u_max_n": None})


def test_sim_runs_the_law_its_help_names_as_default(capsys):
    assert "(default: hinf)" in _option_help("sim", "--law")
    assert main(["sim", "--bus", "ideal", "--duration", "0.05", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["law"] == "hinf"


def test_run_does_not_offer_the_interface_it_refuses(capsys):
    assert "not virtual" in _option_help("run", "--interface")
    assert main(["run", "--interface", "virtual", "--channel", "x"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "canhil sim" in err


@pytest.mark.parametrize("command", ["synth", "codesign"])
def test_synth_and_codesign_document_the_same_exit_status_for_a_design_that_fails(command):
    assert "3 when" in dict(PARSERS)[f"canhil {command}"].description


def test_an_edited_controller_file_is_refused_with_plain_numbers(tmp_path, capsys):
    from canhil.control.law import default_controller_path

    data = json.loads(default_controller_path("hinf").read_text())
    data["K"][1] *= 1.5
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    assert main(["sim", "--controller", str(path), "--duration", "0.01"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the gains were edited" in err
    assert "np." not in err and "-38917.437" in err


def test_an_out_of_range_value_of_numpy_type_is_named_as_a_plain_number():
    import numpy as np

    from canhil.codec.dbc import default_dbc_path, load_database
    from canhil.codec.messages import Contract
    from canhil.errors import InputError

    contract = Contract.from_database(load_database(default_dbc_path()), path=default_dbc_path())
    command = contract.command
    values = dict.fromkeys(command.by_name, 0.0)
    values["FyfDemand"] = np.float64(1e9)
    with pytest.raises(InputError) as refused:
        command.encode(values, counter=0)
    assert "np." not in str(refused.value) and "1000000000.0" in str(refused.value)
    values["FyfDemand"] = np.float64("nan")
    with pytest.raises(InputError) as refused:
        command.encode(values, counter=0)
    assert "np." not in str(refused.value) and "nan" in str(refused.value)


def test_the_review_says_how_many_episodes_it_lists(tmp_path, capsys):
    from canhil.control.law import default_controller_path

    log = tmp_path / "lqr-paper.log"
    assert main(["sim", "--law", "lqr-paper", "--bus", "loaded", "--trace", str(log), "--json"]) == 0
    capsys.readouterr()
    assert main(["trace", "review", str(log), "--controller", str(default_controller_path("lqr-paper"))]) in (0, 3)
    out = capsys.readouterr().out
    saturation = next(line for line in out.splitlines() if line.startswith("saturation:"))
    count = int(re.search(r"(\d+) episodes", saturation).group(1))
    listed = out.split(saturation, 1)[1].split("\n\n", 1)[0].strip().splitlines()
    assert count > 20 and len(listed) == 20 and "(the first 20 listed" in saturation
