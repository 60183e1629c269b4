"""The examples of the README's "Test your own controller" and of docs/your-controller.md run as they are,
in an empty folder outside this repository."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from canhil.codec.messages import Contract
from canhil.ecu.dut import NOT_INPUTS, OUTPUTS, controller_inputs

REPO = Path(__file__).resolve().parents[1]
PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```", re.M | re.S)


def readme_example() -> str:
    section = (REPO / "README.md").read_text(encoding="utf-8").split("## Test your own controller", 1)[1]
    section = section.split("\n## ", 1)[0]
    assert len(section.strip().splitlines()) <= 20  # one short section: the rest is in the docs
    (code,) = PYTHON_BLOCK.findall(section)
    return code


GUIDE = REPO / "docs" / "your-controller.md"
EXAMPLES = [("README", readme_example())] + [
    (f"your-controller.md#{i}", code) for i, code in enumerate(PYTHON_BLOCK.findall(GUIDE.read_text("utf-8")))]


@pytest.mark.parametrize("where, code", EXAMPLES, ids=[w for w, _ in EXAMPLES])
def test_the_example_runs(tmp_path, where, code):
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"{where}:\n{done.stderr[-2000:]}"


def test_the_guide_lists_the_inputs_and_outputs_the_ecu_gives_and_takes():
    text = GUIDE.read_text(encoding="utf-8")
    sensors, chassis = controller_inputs(Contract.load())
    rows = re.findall(r"^\| `(\w+)` \| (VDM_\w+) \|", text, re.M)
    assert rows == [(name, "VDM_Sensors") for name in sensors] + [(name, "VDM_Chassis") for name in chassis]
    assert all(f"`{name}`" in text for name in OUTPUTS) and all(f"`{name}`" in text for name in NOT_INPUTS)


def test_every_name_canhil_hil_exports_is_documented_and_typed():
    import inspect

    import canhil.hil as hil

    assert hil.__doc__ and "run(" in hil.__doc__
    for name in hil.__all__:
        obj = getattr(hil, name)
        if isinstance(obj, tuple):  # a constant: named in the guide
            assert f"`{obj[0]}`" in GUIDE.read_text(encoding="utf-8")
            continue
        assert inspect.getdoc(obj), f"canhil.hil.{name} has no docstring"
        functions = [obj] if inspect.isfunction(obj) else [
            f for k, f in vars(obj).items() if inspect.isfunction(f) and not k.startswith("_")]
        for fn in functions:
            sig = inspect.signature(fn)
            unannotated = [p for p in sig.parameters.values()
                           if p.name not in ("self", "cls") and p.annotation is inspect.Parameter.empty]
            assert not unannotated, f"canhil.hil.{name}: {fn.__name__}({', '.join(p.name for p in unannotated)})"
            assert sig.return_annotation is not inspect.Signature.empty, f"canhil.hil.{name}: {fn.__name__} -> ?"
