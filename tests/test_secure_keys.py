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
    with pytest.raises(FileAccessError, match="key file .*keys.toml does not exist"):
        load_keys(tmp_path / "keys.toml")


# -- a key is never printed; the file is a private regular file, read once ----------------------------------
@pytest.mark.parametrize("text", [
    f'{KEY_HEX} = "LCC_Command"\n',  # key and name swapped
    f'"{KEY_HEX}" = "LCC_Command"\n',
    f'{"abcdef0123456789" * 2} = 12\n',  # a key starting with a letter
    f'LCC_{KEY_HEX} = "{KEY_HEX[:-2]}"\n',  # a key pasted into the name
    f'[{KEY_HEX}]\nx = 1\n',
])
def test_a_key_written_on_the_name_side_is_never_printed(tmp_path, text):
    path = tmp_path / "keys.toml"
    path.write_text(text)
    with pytest.raises(ParseError) as err:
        load_keys(path)
    message = str(err.value)
    assert str(path) in message and "line 1" in message and "\n" not in message
    for fragment in (KEY_HEX[:8], KEY_HEX[8:16], KEY_HEX[-8:], "abcdef01", "23456789"):
        assert fragment not in message


def test_an_entry_with_a_message_name_is_named(tmp_path):
    path = tmp_path / "keys.toml"
    path.write_text(f'VDM_Sensors = "{KEY_HEX}"\nLCC_Command = 12\n')
    with pytest.raises(ParseError, match="key for 'LCC_Command' must be a string"):
        load_keys(path)


def _blocked_reader(path):
    """load_keys(path) in a thread: (its exception, whether it returned within 10 s). A reader blocked on a
    FIFO is released by opening the FIFO for writing, so a test of the old behaviour fails instead of hanging."""
    import os
    import threading

    out = {}

    def read():
        try:
            load_keys(path)
        except Exception as exc:  # noqa: BLE001 - the test looks at what it was
            out["error"] = exc

    worker = threading.Thread(target=read, daemon=True)
    worker.start()
    worker.join(10)
    blocked = worker.is_alive()
    if blocked:
        os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        worker.join(10)
    return out.get("error"), not blocked


def test_a_fifo_as_key_file_is_refused_at_once_for_what_it_is(tmp_path):
    import os

    fifo = tmp_path / "keys.toml"
    os.mkfifo(fifo)
    error, returned = _blocked_reader(fifo)
    assert returned, "reading a FIFO blocked"
    assert isinstance(error, FileAccessError) and "FIFO" in str(error) and str(fifo) in str(error)


@pytest.mark.parametrize("what, says", [("/dev/zero", "character device"), ("sparse", "more than a key file")])
def test_a_device_or_a_huge_file_is_refused_without_reading_it(tmp_path, what, says):
    """In a child with 1 GB of address space: reading /dev/zero or a 3 GB file into memory would end there in
    a MemoryError; refused by what or how big it is, it ends at once."""
    import subprocess
    import sys

    path = what
    if what == "sparse":
        path = tmp_path / "keys.toml"
        with open(path, "wb") as f:
            f.truncate(3 << 30)  # a sparse file: no disk space used
    code = ("import resource, sys\n"
            "resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))\n"
            "from canhil.secure.keys import load_keys\n"
            "from canhil.errors import FileAccessError\n"
            "try:\n    load_keys(sys.argv[1])\nexcept FileAccessError as exc:\n    print(exc)\n")
    p = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and says in p.stdout and str(path) in p.stdout, p.stderr[-400:]


def _sim_with_keys(keys, *extra):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "canhil", "sim", "--bus", "ideal", "--scenario", "step",
                           "--duration", "0.05", "--secoc", str(keys), *extra],
                          capture_output=True, text=True, timeout=120)


def test_sim_and_review_refuse_a_fifo_as_key_file_instead_of_waiting_on_it(tmp_path):
    import os
    import subprocess
    import sys

    fifo = tmp_path / "keys.toml"
    os.mkfifo(fifo)
    log = tmp_path / "loop.log"
    log.write_text("(0.000656) can0 050#32E5DFAE\n")
    sim = _sim_with_keys(fifo)
    review = subprocess.run([sys.executable, "-m", "canhil", "trace", "review", str(log), "--secoc", str(fifo)],
                            capture_output=True, text=True, timeout=120)
    for p in (sim, review):
        assert p.returncode == 1 and p.stderr.count("\n") == 1, p.stderr
        assert f"key file {fifo} is a FIFO (named pipe), not a regular file" in p.stderr


def test_sim_reads_its_key_file_once_for_both_ecus(tmp_path, capsys):
    """Both ECUs of ``canhil sim`` use the keys of one read of the file (a file changed between two reads
    would give them different keys)."""
    import sys

    from canhil.cli import main

    keys = tmp_path / "keys.toml"
    keys.write_text(f'LCC_Command = "{KEY_HEX}"\n')
    keys.chmod(0o600)
    opened = _OPENS.setdefault(str(keys), [])
    if not _HOOKED:
        sys.addaudithook(_count_opens)
        _HOOKED.append(True)
    assert main(["sim", "--bus", "ideal", "--scenario", "step", "--duration", "0.05", "--secoc", str(keys)]) == 0
    assert len(opened) == 1
    assert capsys.readouterr().err == ""  # a private key file: no warning


_OPENS: dict[str, list[str]] = {}
_HOOKED: list[bool] = []


def _count_opens(event, args):
    """An audit hook (it cannot be removed: it only counts opens of the paths in _OPENS)."""
    if event == "open" and args and str(args[0]) in _OPENS:
        _OPENS[str(args[0])].append(event)


def test_a_key_file_others_can_read_is_used_with_one_line_of_warning(tmp_path):
    keys = tmp_path / "keys.toml"
    keys.write_text(f'LCC_Command = "{KEY_HEX}"\n')
    keys.chmod(0o644)
    p = _sim_with_keys(keys)
    assert p.returncode == 0
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("canhil sim: warning: key file"), p.stderr
    assert "mode 0644" in p.stderr and "chmod 600" in p.stderr and KEY_HEX not in p.stderr + p.stdout


@pytest.mark.parametrize("kind", ["directory", "FIFO"])
def test_attack_report_says_what_a_key_path_is_rather_than_not_found(tmp_path, capsys, kind):
    import os

    from canhil.cli import main

    path = tmp_path / "keys"
    if kind == "directory":
        path.mkdir()
        says = "is a directory"
    else:
        os.mkfifo(path)
        says = "is a FIFO (named pipe)"
    assert main(["attack", "report", "--secoc", str(path)]) == 1
    err = capsys.readouterr().err
    assert says in err and "not found" not in err and err.count("\n") == 1
