"""The package import graph is the one ARCHITECTURE.md draws: no cycle, nothing upward, imports at the top."""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "canhil"


def _package(path: Path) -> str:
    parts = path.relative_to(SRC).parts
    return parts[0][:-3] if len(parts) == 1 else parts[0]


def _imported(node: ast.AST) -> list[str]:
    if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
        return [node.module]
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    return []


def code_graph() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = defaultdict(set)
    for path in SRC.rglob("*.py"):
        pkg = _package(path)
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            for name in _imported(node):
                parts = name.split(".")
                if parts[0] == "canhil" and len(parts) > 1 and parts[1] != pkg:
                    edges[pkg].add(parts[1])
    return dict(edges)


def documented_graph() -> dict[str, set[str]]:
    text = (REPO / "ARCHITECTURE.md").read_text(encoding="utf-8")
    block = text.split("## Import direction", 1)[1].split("```", 2)[1]
    edges = {}
    for line in block.strip().splitlines():
        m = re.fullmatch(r"(\w+)\s+->\s+(.+)", line.strip())
        assert m, f"ARCHITECTURE.md: not an import line: {line!r}"
        edges[m.group(1)] = {p.strip() for p in m.group(2).split(",")}
    return edges


def test_architecture_draws_the_graph_the_imports_make():
    assert code_graph() == documented_graph()


def test_the_package_graph_has_no_cycle_and_nothing_imports_the_cli():
    graph = code_graph()
    assert not any("cli" in deps for pkg, deps in graph.items() if pkg != "__main__")
    done: set[str] = set()
    while len(done) < len(graph):
        ready = [p for p, deps in graph.items() if p not in done and deps - {p} <= done | (deps - set(graph))]
        assert ready, f"import cycle among {sorted(set(graph) - done)}"
        done.update(ready)


# The exceptions, said where they are: the controller file check loads numpy, which a start whose file is
# already known to pass (the on-disk cache) must not pay for; canhil.hil loads numpy and the user's code, which
# neither a packaged-law run nor the start of every pytest session (the plugin) must pay for.
LAZY = {("src/canhil/cli/_ecu_args.py", "_reverify"), ("src/canhil/cli/_ecu_args.py", "check"),
        ("src/canhil/cli/_dut.py", "load_dut"), ("src/canhil/cli/_dut.py", "judge_and_report"),
        ("src/canhil/pytest_plugin.py", "run"), ("src/canhil/pytest_plugin.py", "run_realtime")}


def test_no_canhil_module_is_imported_inside_a_function():
    found = []
    for path in SRC.rglob("*.py"):
        for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            if (str(path.relative_to(REPO)), fn.name) in LAZY:
                continue
            for node in ast.walk(fn):
                for name in _imported(node):
                    root = name.split(".")[0]
                    if root == "canhil":
                        found.append(f"{path.relative_to(REPO)}:{node.lineno} imports {name}")
    assert not found, "\n".join(found)

