"""Key files: good ones load, bad ones are one-line errors that name the file and never the key."""

from __future__ import annotations

import pytest

from canhil.errors import FileAccessError, ParseError
from canhil.secure.keys import Key, load_keys

KEY_HEX = "2b7e151628aed2a6abf7158809cf4f3c"


def test_a_key_file_gives_one_key_per_message(tmp_path):
    path = tmp_path / "keys.toml"
    path.write_text(f'LCC_Command = "{KEY_HEX}"\nVDM_Sensors = "{"00" * 16}"\n')
    keys = load_keys(path)
    assert keys == {"LCC_Command": Key(bytes.fromhex(KEY_HEX)), "VDM_Sensors": Key(bytes(16))}
    assert KEY_HEX not in repr(keys)


@pytest.mark.parametrize(
    "text, says",
    [
        (f'LCC_Command = "{KEY_HEX[:-2]}"\n', "15 bytes"),
        (f'LCC_Command = "{KEY_HEX}00"\n', "17 bytes"),
        (f'LCC_Command = "{KEY_HEX[:-1]}x"\n', "not hex"),
        (f'LCC_Command = "{KEY_HEX[:-1]}"\n', "not hex"),
        (f"LCC_Command = 0x{KEY_HEX[:8]}\n", "must be a string"),
        (f'LCC_Command = "{KEY_HEX}\n', "not valid TOML"),
        (f"LCC_Command {KEY_HEX}\n", "not valid TOML"),
        ("", "no keys"),
        (b"\xff\xfe", "not UTF-8"),
    ],
)
def test_malformed_key_files_name_the_file_and_not_the_key(tmp_path, text, says):
    path = tmp_path / "keys.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ParseError) as err:
        load_keys(path)
    message = str(err.value)
    assert says in message and str(path) in message and "\n" not in message
    for fragment in (KEY_HEX[:8], KEY_HEX[8:16], KEY_HEX[-8:]):
        assert fragment not in message


def test_a_missing_key_file_is_a_file_access_error(tmp_path):
    with pytest.raises(FileAccessError, match="keys.toml: key file not found"):
        load_keys(tmp_path / "keys.toml")
