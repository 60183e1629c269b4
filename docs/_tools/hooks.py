"""MkDocs hooks: the reference pages, generated from the code at every build so that they cannot go stale.

* ``reference/cli.md``: every command and action of ``canhil``, from the argparse parsers themselves (the same
  ones ``--help`` prints), so a new subcommand or option appears without an edit here.
* ``reference/api/index.md`` and one page per package listed under ``extra.api`` in mkdocs.yml: the public
  modules of each package, rendered from their docstrings by mkdocstrings. The hook also puts those pages into
  the nav, under the ``reference/api/index.md`` entry, so a new package is one line of mkdocs.yml.

Written by hand because no plugin does it for argparse with Markdown output (mkdocs-click is for click;
sphinx-argparse for Sphinx): the walk is twenty lines.
"""

from __future__ import annotations

import argparse
import pkgutil
import re
from typing import Any

from mkdocs.structure.files import File, Files

API_INDEX = "reference/api/index.md"
CLI_PAGE = "reference/cli.md"
USAGE_WIDTH = 100
_MARKDOWN = re.compile(r"([\\`*_\[\]<>|])")


def _escape(text: str) -> str:
    """Help text as literal Markdown (a "|Fyf|" must not split a table cell, nor "int(r_d)" start emphasis)."""
    return _MARKDOWN.sub(r"\\\1", " ".join(text.split()))


def _api_packages(config: Any) -> list[str]:
    return list((config.get("extra") or {}).get("api") or [])


# -- the command line -------------------------------------------------------------------------------------------
def _usage(parser: argparse.ArgumentParser) -> str:
    formatter = argparse.HelpFormatter(parser.prog, width=USAGE_WIDTH)
    formatter.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups)
    return formatter.format_help().strip()


def _argument_row(action: argparse.Action) -> str:
    if action.option_strings:
        name = ", ".join(action.option_strings)
        if action.nargs != 0:
            name += " " + (action.metavar or (action.dest.upper() if not action.choices else
                                              "{" + ",".join(map(str, action.choices)) + "}"))
    else:
        name = action.metavar or action.dest
        if action.nargs in ("+", "*"):
            name += " …"
    notes = []
    if action.required and action.option_strings:
        notes.append("required")
    if action.choices and action.metavar:
        notes.append("one of " + ", ".join(map(str, action.choices)))
    help_text = _escape(action.help or "") + ("".join(f" ({n})" for n in notes))
    return f"| `{name}` | {help_text} |"


def _command_section(name: str, parser: argparse.ArgumentParser, level: int) -> list[str]:
    out = [f"{'#' * level} `{name}`", ""]
    if parser.description:
        out += [_escape(parser.description), ""]
    out += ["```text", _usage(parser), "```", ""]
    arguments = [a for a in parser._actions
                 if a.help != argparse.SUPPRESS and not isinstance(a, (argparse._HelpAction,
                                                                       argparse._SubParsersAction))]
    if arguments:
        out += ["| argument | what it does |", "|---|---|", *(_argument_row(a) for a in arguments), ""]
    if parser.epilog:
        out += [_escape(parser.epilog), ""]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            out += _subcommands(name, action, level + 1, "action")
    return out


def _subcommands(name: str, action: argparse._SubParsersAction, level: int, what: str) -> list[str]:
    """A table of the subcommands of ``name`` with a link to each, then each one's section."""
    helps = {c.dest: c.help for c in action._choices_actions}
    out = [f"| {what} | what it does |", "|---|---|"]
    link = (lambda sub: f"canhil {sub}") if what == "command" else (lambda sub: sub)
    out += [f"| [`{link(sub)}`](#{_anchor(f'{name} {sub}')}) | {_escape(helps.get(sub) or '')} |"
            for sub in action.choices]
    out.append("")
    for sub, sub_parser in action.choices.items():
        out += _command_section(f"{name} {sub}", sub_parser, level)
    return out


def _anchor(title: str) -> str:
    """The id the toc extension gives a heading "`canhil bus frame`"."""
    return re.sub(r"[^\w-]", "", title.lower().replace(" ", "-"))


def cli_reference() -> str:
    from canhil.cli import build_parser

    parser = build_parser()
    lines = ["# Command line", "",
             "Every command and option of `canhil`, generated from the parsers that `canhil COMMAND --help` "
             "prints. Exit status: 0 success, 1 an error (one line on stderr naming the file, line or field), "
             "2 a usage error, 3 a verdict that fails (`synth`, `codesign`, `trace review --controller`), "
             "130 interrupted.", ""]
    top = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return "\n".join(lines + _subcommands("canhil", top, 2, "command")) + "\n"


# -- the Python API ---------------------------------------------------------------------------------------------
def _public_modules(package: str) -> list[str]:
    module = __import__(package, fromlist=["__path__"])
    if not hasattr(module, "__path__"):
        return [package]
    return [package] + [f"{package}.{m.name}" for m in pkgutil.iter_modules(module.__path__)
                        if not m.name.startswith("_") and not m.ispkg]


def api_index(packages: list[str]) -> str:
    lines = ["# Python API", "",
             "The documented modules of each package, generated from their docstrings at every build. The layers "
             "and what each package may import are on the [architecture](../../architecture.md) page.", "",
             "| package | what it does |", "|---|---|"]
    for package in packages:
        doc = (__import__(package, fromlist=["__doc__"]).__doc__ or "").strip().split("\n\n")[0]
        lines.append(f"| [`{package}`]({package}.md) | {_escape(doc)} |")
    return "\n".join(lines) + "\n"


def api_page(package: str) -> str:
    lines = [f"# `{package}`", ""]
    for module in _public_modules(package):
        lines += [f"::: {module}", "    options:", "      show_root_heading: true", ""]
    return "\n".join(lines)


# -- MkDocs events ----------------------------------------------------------------------------------------------
def on_config(config: Any) -> Any:
    """Put the generated API pages into the nav, right after the entry of their index."""
    pages = [{package: f"reference/api/{package}.md"} for package in _api_packages(config)]

    def expand(items: list) -> list:
        out = []
        for item in items:
            if isinstance(item, dict):
                ((title, value),) = item.items()
                if value == API_INDEX:
                    out.append({title: [API_INDEX, *pages]})
                    continue
                if isinstance(value, list):
                    item = {title: expand(value)}
            out.append(item)
        return out

    if config.get("nav"):
        config["nav"] = expand(config["nav"])
    return config


def on_files(files: Files, config: Any) -> Files:
    generated = {CLI_PAGE: cli_reference(), API_INDEX: api_index(_api_packages(config))}
    generated.update({f"reference/api/{p}.md": api_page(p) for p in _api_packages(config)})
    for uri, content in generated.items():
        if files.get_file_from_path(uri) is not None:
            raise SystemExit(f"docs/{uri} is generated at build time: remove the file from docs/")
        files.append(File.generated(config, uri, content=content))
    return files


