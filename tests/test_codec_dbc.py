"""The bus description: it loads strictly, carries the contract, and its load is busy but schedulable."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from canhil.codec import Contract, CtrlStatus, default_dbc_path, load_database
from canhil.errors import FileAccessError, ParseError

REPO_DBC = Path(__file__).resolve().parents[1] / "dbc" / "canhil.dbc"
CONTROL = ("VDM_Sensors", "VDM_Chassis", "LCC_Command")


def worst_bits(message) -> int:
    return (80 if message.is_extended_frame else 55) + 10 * message.length


def utilisation(messages, bitrate: int) -> float:
    return sum(worst_bits(m) / (m.cycle_time / 1000) for m in messages) / bitrate


def test_default_path_is_the_repository_dbc():
    assert default_dbc_path().resolve() == REPO_DBC


def test_contract_loads_from_the_real_dbc():
    contract = Contract.load()
    ids = (contract.sensors.frame_id, contract.command.frame_id, contract.chassis.frame_id)
    assert ids == (0x1A0, 0x1A1, 0x1A2)
    assert len({contract.sensors.data_id, contract.chassis.data_id, contract.command.data_id}) == 3
    assert all(c.cycle_time_ms == 10 for c in (contract.sensors, contract.chassis, contract.command))
    choices = contract.command.by_name["CtrlStatus"].choices
    assert {str(v): int(k) for k, v in choices.items()} == {s.name: s.value for s in CtrlStatus}
    assert "SteerAngleActual" in contract.chassis.by_name


def test_bus_mix_is_realistic_and_schedulable_at_125k():
    db = load_database()
    messages = db.messages
    assert all(m.length <= 8 and m.cycle_time for m in messages)
    assert {m.cycle_time for m in messages} >= {10, 1000}
    assert any(m.is_extended_frame for m in messages)
    restbus = [m for m in messages if m.name not in CONTROL]
    above = [m for m in restbus if not m.is_extended_frame and m.frame_id < 0x1A0]
    share_above = utilisation(above, 125_000) / utilisation(restbus, 125_000)
    assert 0.4 <= share_above <= 0.6  # about half of the restbus load outranks the control loop
    total = utilisation(messages, 125_000)
    assert 0.75 <= total <= 0.85  # busy but below 1 (the restbus alone is ~0.49)
    assert utilisation(messages, 500_000) < 0.25


def test_cantools_command_line_reads_it():
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(REPO_DBC)], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    assert all(name in out for name in CONTROL) and "Cycle time:     10 ms" in out


def test_missing_file_is_a_file_error(tmp_path):
    with pytest.raises(FileAccessError, match="nope.dbc does not exist"):
        load_database(tmp_path / "nope.dbc")
    with pytest.raises(FileAccessError, match="is a directory"):
        load_database(tmp_path)


def test_syntax_error_names_file_and_line(tmp_path):
    lines = REPO_DBC.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith(" SG_ YawRate"))
    lines[at] = " SG_ YawRate 20|15@1- (0.0001,0) [-1.6384|1.6383] \"rad/s\" LCC"
    broken = tmp_path / "broken.dbc"
    broken.write_text("\n".join(lines) + "\n")
    with pytest.raises(ParseError) as info:
        load_database(broken)
    assert str(info.value).startswith(f"{broken}:{at + 1}: invalid DBC syntax at column")
    assert info.value.line == at + 1


def test_binary_and_overlapping_files_are_parse_errors(tmp_path):
    binary = tmp_path / "binary.dbc"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ParseError, match="binary.dbc"):
        load_database(binary)
    overlap = tmp_path / "overlap.dbc"
    overlap.write_text(REPO_DBC.read_text().replace(" SG_ LatAccel : 47|8@1-", " SG_ LatAccel : 40|8@1-"))
    with pytest.raises(ParseError, match="overlapping"):
        load_database(overlap)


def test_contract_names_what_is_missing(tmp_path):
    text = REPO_DBC.read_text().replace(" SG_ EchoSampleTime : 16|8@1+", " SG_ EchoTime : 16|8@1+")
    path = tmp_path / "canhil.dbc"
    path.write_text(text.replace("VAL_ 417 EchoSampleTime", "VAL_ 417 EchoTime"))
    expected = r"canhil\.dbc: message 'LCC_Command' lacks signal 'EchoSampleTime'$"
    with pytest.raises(ParseError, match=expected):
        Contract.load(path)
    no_id = tmp_path / "noid.dbc"
    no_id.write_text(REPO_DBC.read_text().replace('BA_ "E2E_DataID" BO_ 417 3105;\n', ""))
    with pytest.raises(ParseError, match="'LCC_Command' has no E2E_DataID"):
        Contract.load(no_id)


def test_a_byte_cp1252_does_not_define_is_read_as_cantools_reads_it(tmp_path):
    """cantools reads a DBC as cp1252 with ``errors='replace'``: a byte cp1252 leaves undefined (0x81, 0x8D,
    0x8F, 0x90, 0x9D) becomes U+FFFD and the file loads, strictly or not; so it does here."""
    import cantools

    from canhil.codec.network import load_network

    text = REPO_DBC.read_bytes().replace(b"Vehicle dynamics module", b"Vehicle dynamics \x81\x8d\x8f\x90\x9d", 1)
    assert text != REPO_DBC.read_bytes()
    path = tmp_path / "odd.dbc"
    path.write_bytes(text)
    theirs = cantools.database.load_file(path)
    for strict in (True, False):
        ours = load_database(path, strict=strict)
        assert [m.name for m in ours.messages] == [m.name for m in theirs.messages]
        assert ours.get_node_by_name("VDM").comment == theirs.get_node_by_name("VDM").comment
        assert "\ufffd" in ours.get_node_by_name("VDM").comment
        assert [m.name for m in load_network(path, strict=strict).messages] == [m.name for m in theirs.messages]
