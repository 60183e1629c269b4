"""The docs cannot go stale: the site builds in strict mode (a broken link, a missing anchor or a page left out of
the nav fails), it loads nothing from elsewhere, and every example on its pages runs — every Python block, every
shell block marked ``<!-- runnable -->`` — and every ``canhil`` command line of the docs and the README parses.

The docs tools come with the ``docs`` extra, which ``test`` includes: without them these tests skip with the
reason, except in CI (``CI=true``), where they must run."""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from canhil.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
README = REPO / "README.md"
PAGES = sorted(DOCS.glob("*.md"))
# a fenced block, with the marker line right before it when it is to be run
FENCE = re.compile(r"^(?P<marker><!-- runnable -->\n)?```(?P<lang>[\w-]*)[^\n]*\n(?P<body>.*?)^```[ \t]*$",
                   re.M | re.S)
SHELL = {"sh", "bash", "shell", "console"}
CONTROL = {"&&", "||", "|", ";", "&"}
REDIRECT = {">", ">>", "<", "2>", "&>"}
# what a page may load: its own files only (an <a href> to another site is a link, not a load)
EXTERNAL_LOAD = re.compile(r"<(?:script|link|img|iframe|source|video|audio)\b[^>]*\b(?:src|href)=[\"'](?:https?:)?//",
                           re.I)
EXTERNAL_CSS = re.compile(r"(?:url\(\s*[\"']?|@import\s+[\"'])(?:https?:)?//", re.I)


DOCS_TOOLS = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers")  # mkdocs-material, its python handler


def _need_docs_tools() -> None:
    missing = [name for name in DOCS_TOOLS if importlib.util.find_spec(name) is None]
    if missing:
        reason = f"the docs tools are not installed ({', '.join(missing)}): pip install -e '.[docs]'"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)


def _build(config_dir: Path, site: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
                          cwd=config_dir, capture_output=True, text=True, env=env, timeout=600)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    _need_docs_tools()
    out = tmp_path_factory.mktemp("site")
    done = _build(REPO, out)
    assert done.returncode == 0, f"mkdocs build --strict failed:\n{done.stderr[-3000:]}"
    return out


def blocks(path: Path) -> list[tuple[str, str, bool]]:
    """(language, body, runnable) of every fenced block of a page."""
    text = path.read_text(encoding="utf-8")
    return [(m["lang"], m["body"], m["marker"] is not None) for m in FENCE.finditer(text)]


def _commands(script: str) -> list[list[str]]:
    """The simple commands of a shell script: words without redirections, split at lines and control operators."""
    commands = []
    for line in script.replace("\\\n", " ").splitlines():
        lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True  # words are what the shell makes of them: "injection:2-3" is one
        words, skip = [], False
        for token in lexer:
            if token in CONTROL:
                commands.append(words)
                words = []
            elif skip:
                skip = False
            elif token in REDIRECT:
                skip = True
            else:
                words.append(token)
        commands.append(words)
    return [c for c in commands if c]


def _canhil_lines(path: Path) -> list[tuple[str, list[str]]]:
    out = []
    for lang, body, _ in blocks(path):
        if lang in SHELL:
            out += [(f"{path.name}: {' '.join(c)}", c[1:]) for c in _commands(body)
                    if Path(c[0]).name == "canhil"]
    return out


CANHIL_LINES = [line for page in [README, *PAGES] for line in _canhil_lines(page)]


# -- the site --------------------------------------------------------------------------------------------------
def test_the_site_builds_strictly_with_every_command_and_package_in_its_reference(site):
    cli = (site / "reference" / "cli" / "index.html").read_text(encoding="utf-8")
    from canhil.cli._common import subparsers

    for name, _ in subparsers(build_parser()):
        assert f"<code>canhil {name}</code>" in cli, f"canhil {name} has no section in the command-line reference"
    bus = (site / "reference" / "api" / "canhil.bus" / "index.html").read_text(encoding="utf-8")
    assert "exact_bits" in bus and "canhil.bus.rta" in bus  # rendered from the docstrings
    assert ":class:" not in bus and ":func:" not in bus  # the docstrings' Sphinx roles shown as code


def test_the_site_loads_nothing_from_elsewhere(site):
    loads = []
    for path in site.rglob("*"):
        if path.suffix in (".html", ".css", ".js") and path.is_file():
            text = path.read_text(encoding="utf-8", errors="replace")
            pattern = EXTERNAL_LOAD if path.suffix == ".html" else EXTERNAL_CSS
            loads += [f"{path.relative_to(site)}: {m.group(0)[:80]}" for m in pattern.finditer(text)]
    assert not loads, "the site would load from another host:\n" + "\n".join(loads[:20])


def test_a_page_left_out_of_the_nav_and_a_broken_link_fail_the_build(tmp_path):
    _need_docs_tools()
    shutil.copy(REPO / "mkdocs.yml", tmp_path / "mkdocs.yml")
    shutil.copytree(DOCS, tmp_path / "docs")
    for name in ("src", "dbc", "ARCHITECTURE.md"):
        (tmp_path / name).symlink_to(REPO / name)
    (tmp_path / "docs" / "orphan.md").write_text("# Not in the nav\n\nSee [nowhere](nowhere.md).\n")
    done = _build(tmp_path, tmp_path / "site")
    assert done.returncode != 0
    assert "orphan.md" in done.stderr and "not included in the \"nav\"" in done.stderr
    assert "nowhere.md" in done.stderr


# -- the examples ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("where, argv", CANHIL_LINES, ids=[w for w, _ in CANHIL_LINES])
def test_every_canhil_command_of_the_docs_parses(where, argv, capsys):
    try:
        args = build_parser(argv[0] if argv else None).parse_args(argv)
    except SystemExit as stop:
        pytest.fail(f"{where}: {capsys.readouterr().err.strip() or f'exit {stop.code}'}")
    assert getattr(args, "_run", None) is not None, f"{where}: names no command"


def test_the_readme_holds_the_ci_command_and_stays_short():
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8").strip().splitlines()[-1]
    text = README.read_text(encoding="utf-8")
    assert ci in text, f"the README does not show what CI runs: {ci}"
    assert len(text.splitlines()) <= 200


def _run_dir(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    """An empty folder with the checkout's dbc/ and src/ and an empty out/, and an environment whose PATH starts
    with this interpreter's scripts (its canhil)."""
    for name in ("dbc", "src"):
        (tmp_path / name).symlink_to(REPO / name)
    (tmp_path / "out").mkdir()
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    return tmp_path, env


RUNNABLE = [(page.name, [body for lang, body, run in blocks(page) if run]) for page in PAGES]
RUNNABLE = [(name, bodies) for name, bodies in RUNNABLE if bodies]


@pytest.mark.parametrize("page, scripts", RUNNABLE, ids=[name for name, _ in RUNNABLE])
def test_the_runnable_shell_blocks_run(tmp_path, page, scripts):
    cwd, env = _run_dir(tmp_path)
    for script in scripts:
        done = subprocess.run(["bash", "-e", "-c", script], cwd=cwd, env=env, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, f"{page}: {script.strip()}\nexit {done.returncode}: {done.stderr[-1500:]}"


PYTHON = [(f"{page.name}#{i}", body) for page in PAGES
          for i, body in enumerate(b for lang, b, _ in blocks(page) if lang in ("python", "py"))]


@pytest.mark.parametrize("where, code", PYTHON, ids=[w for w, _ in PYTHON])
def test_the_python_examples_run(tmp_path, where, code):
    cwd, env = _run_dir(tmp_path)
    done = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, f"{where}:\n{done.stderr[-1500:]}"


def test_every_marked_block_is_a_shell_block_and_the_docs_have_examples():
    marked = [(page.name, lang) for page in PAGES for lang, _, run in blocks(page) if run and lang not in SHELL]
    assert not marked, f"<!-- runnable --> before a block that is not shell: {marked}"
    assert len(RUNNABLE) >= 5 and len(PYTHON) >= 2 and len(CANHIL_LINES) >= 30
