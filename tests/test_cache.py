"""The on-disk cache: a hit skips the build, a corrupt or racing entry never gives a wrong value."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from canhil import cache
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract
from canhil.control.law import default_controller_path


@pytest.fixture
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv("CANHIL_CACHE_DIR", str(folder))
    return folder


def test_a_hit_does_not_build_again(cache_dir: Path) -> None:
    calls = []

    def build() -> dict:
        calls.append(1)
        return {"value": 42}

    assert cache.cached("t", ("k",), build) == {"value": 42}
    assert cache.cached("t", ("k",), build) == {"value": 42}
    assert len(calls) == 1
    assert cache.cached("t", ("other",), build) == {"value": 42} and len(calls) == 2
    assert [p.suffix for p in cache_dir.iterdir()] == [".pickle", ".pickle"]  # no temporary files left


@pytest.mark.parametrize("content", [b"", b"\x80\x05garbage", pickle.dumps({"value": 1})[:-3]])
def test_a_corrupt_entry_is_rebuilt_and_replaced(cache_dir: Path, content: bytes) -> None:
    path = cache.entry_path("t", "k")
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    assert cache.cached("t", ("k",), lambda: "fresh") == "fresh"
    assert pickle.loads(path.read_bytes()) == "fresh"


def test_compiled_code_is_kept_by_its_source_and_a_corrupt_entry_is_compiled_again(cache_dir: Path) -> None:
    def run(code) -> int:
        space: dict = {}
        exec(code, space)  # noqa: S102 - the test's own source
        return space["f"](2)

    source = "def f(x):\n    return x * 21\n"
    first = cache.compiled_code(source, "<t>")
    [entry] = cache_dir.iterdir()
    again = cache.compiled_code(source, "<t>")
    assert run(first) == run(again) == 42 and again is not first and again.co_filename == "<t>"
    assert run(cache.compiled_code(source.replace("21", "2"), "<t>")) == 4  # another source, another entry
    entry.write_bytes(b"\xe3garbage")
    assert run(cache.compiled_code(source, "<t>")) == 42
    assert entry.read_bytes() != b"\xe3garbage"  # replaced


def test_an_unwritable_or_disabled_cache_only_means_building(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("CANHIL_CACHE_DIR", str(blocker / "cache"))
    assert cache.cached("t", ("k",), lambda: 1) == 1
    monkeypatch.setenv("CANHIL_CACHE_DIR", "")
    assert cache.entry_path("t", "k") is None and cache.cached("t", ("k",), lambda: 2) == 2


WRITER = """
import sys
from canhil import cache
for i in range(200):
    assert cache.cached("race", ("k",), lambda: list(range(1000))) == list(range(1000))
"""


def test_concurrent_writers_and_readers_always_see_a_whole_value(cache_dir: Path) -> None:
    env = {**os.environ, "CANHIL_CACHE_DIR": str(cache_dir)}
    procs = [subprocess.Popen([sys.executable, "-c", WRITER], env=env, stderr=subprocess.PIPE) for _ in range(3)]
    for cache_file in [cache.entry_path("race", "k")] * 50:
        if cache_file.exists():
            os.unlink(cache_file)  # readers must also survive an entry vanishing under them
    errors = [p.communicate()[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], errors
    assert not list(cache_dir.glob("*.tmp"))


def test_a_cached_database_gives_the_same_contract_and_a_changed_file_is_parsed_again(
        cache_dir: Path, tmp_path: Path) -> None:
    dbc = tmp_path / "net.dbc"
    dbc.write_bytes(default_dbc_path().read_bytes())
    parsed = load_database(dbc)
    assert len(list(cache_dir.glob("database-*.pickle"))) == 1
    hit = load_database(dbc)
    assert hit is not parsed
    a, b = Contract.from_database(parsed, path=dbc), Contract.from_database(hit, path=dbc)
    assert [(c.name, c.frame_id, c.signals, c.data_id, c.cycle_time_ms) for c in (a.sensors, a.chassis, a.command)] \
        == [(c.name, c.frame_id, c.signals, c.data_id, c.cycle_time_ms) for c in (b.sensors, b.chassis, b.command)]
    assert [(m.name, m.cycle_time, m.senders) for m in hit.messages] == \
           [(m.name, m.cycle_time, m.senders) for m in parsed.messages]
    text = dbc.read_text(encoding="cp1252")
    dbc.write_text(text.replace('BA_ "GenMsgCycleTime" BO_ 80 100;', 'BA_ "GenMsgCycleTime" BO_ 80 200;'),
                   encoding="cp1252")
    assert load_database(dbc).get_message_by_name("ABG_Status").cycle_time == 200
    assert len(list(cache_dir.glob("database-*.pickle"))) == 2


START = """
import sys
from canhil.cli import main
assert main(["sim", "--bus", "ideal", "--duration", "0.01", "--controller", sys.argv[1]]) == {rc}
print("numpy" in sys.modules)
"""


def test_a_verified_controller_file_is_not_checked_again_but_an_edited_one_is(cache_dir: Path, tmp_path: Path) -> None:
    good = tmp_path / "hinf.json"
    doc = json.loads(default_controller_path("hinf").read_text())
    good.write_text(json.dumps(doc))
    env = {**os.environ, "CANHIL_CACHE_DIR": str(cache_dir)}

    def start(path: Path, rc: int) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", START.format(rc=rc), str(path)], env=env, capture_output=True,
                              text=True, check=True)

    assert start(good, 0).stdout.split()[-1] == "True"  # checked: the check needs numpy
    assert start(good, 0).stdout.split()[-1] == "False"  # remembered: no check, no numpy
    doc["K"][1] = -40000.0
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(doc))
    refused = start(edited, 1)
    assert "field 'K'" in refused.stderr and str(edited) in refused.stderr
    assert "field 'K'" in start(edited, 1).stderr  # a refusal is never remembered as a pass
