"""The check that canhil's compiled modules were built from the C sources beside them (canhil.compiled)."""

from __future__ import annotations

import hashlib
import os
from importlib.machinery import EXTENSION_SUFFIXES
from types import SimpleNamespace

import pytest

from canhil import compiled
from canhil.cli import main
from canhil.errors import BuildError, CanhilError


def test_this_checkout_runs_the_build_of_its_own_sources():
    """A fresh install (and CI) must pass its own check: otherwise every command would refuse to run."""
    assert compiled.stale() == []
    for name in compiled.MODULES:
        source = compiled.PACKAGE / f"{name}.c"
        if source.is_file():
            module = __import__(f"canhil.{name}", fromlist=["SOURCE_SHA256"])
            assert module.SOURCE_SHA256 == hashlib.sha256(source.read_bytes()).hexdigest()


def _package(tmp_path, source: bytes, built_first: bool):
    """A package folder with every module's source and a build of it, the build older or newer than it."""
    for name in compiled.MODULES:
        src, lib = tmp_path / f"{name}.c", tmp_path / f"{name}{EXTENSION_SUFFIXES[0]}"
        src.write_bytes(source)
        lib.write_bytes(b"")
        built, edited = (1_000_000_000, 2_000_000_000) if built_first else (2_000_000_000, 1_000_000_000)
        os.utime(lib, ns=(built, built))
        os.utime(src, ns=(edited, edited))
    return tmp_path


def test_a_source_edited_after_its_build_is_found(tmp_path):
    package = _package(tmp_path, b"int x = 2;\n", built_first=True)
    old = SimpleNamespace(SOURCE_SHA256=hashlib.sha256(b"int x = 1;\n").hexdigest())
    problems = compiled.stale(package, lambda name: old)
    assert [p.split(" was built")[0] for p in problems] == [f"canhil.{n}" for n in compiled.MODULES]
    assert all(str(package / f"{n}.c") in p for n, p in zip(compiled.MODULES, problems))


def test_a_source_touched_but_unchanged_is_not_a_stale_build(tmp_path):
    package = _package(tmp_path, b"int x = 1;\n", built_first=True)
    same = SimpleNamespace(SOURCE_SHA256=hashlib.sha256(b"int x = 1;\n").hexdigest())
    assert compiled.stale(package, lambda name: same) == []


def test_a_build_newer_than_its_source_is_not_loaded_to_be_checked(tmp_path):
    package = _package(tmp_path, b"int x = 1;\n", built_first=False)

    def load(name):
        raise AssertionError(f"{name} loaded")

    assert compiled.stale(package, load) == []


def test_a_module_that_cannot_be_loaded_is_named(tmp_path):
    package = _package(tmp_path, b"int x = 1;\n", built_first=True)

    def load(name):
        raise ImportError(f"No module named {name!r}")

    assert compiled.stale(package, load)[0].startswith("canhil._core cannot be loaded (No module named")


def test_a_wheel_without_sources_is_not_checked(tmp_path):
    def load(name):
        raise AssertionError(f"{name} loaded")

    assert compiled.stale(tmp_path, load) == []


def test_a_stale_build_stops_every_command_with_one_line(monkeypatch, capsys):
    monkeypatch.setattr(compiled, "_checked", False)
    monkeypatch.setattr(compiled, "stale", lambda: ["canhil._core was built from another _core.c than x/_core.c"])
    with pytest.raises(BuildError) as info:
        compiled.check_build()
    assert isinstance(info.value, CanhilError) and isinstance(info.value, ImportError)
    assert main(["bus", "frame", "123#00"]) == 1
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and "canhil bus: error: canhil._core was built from another _core.c" in err
    assert "run `pip install -e .` again" in err
