"""mkdocs hooks: pages generated from the code at build time, so they cannot drift from it.

* ``config-reference.md`` — every table and key of the configuration schema
  (:func:`minattention.experiments._reference.config_reference_markdown`).
* ``cli-reference.md`` — every command and option of :func:`minattention.app.cli.build_parser`
  (options whose help is suppressed, i.e. test hooks, are left out).

Registered in ``mkdocs.yml`` under ``hooks:``; needs ``minattention`` importable (``make docs``
builds with the project's virtual environment).
"""

from __future__ import annotations

import argparse


def _md(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _flags(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    names = ", ".join(f"`{s}`" for s in action.option_strings)
    if action.nargs == 0:
        return names
    if action.choices:
        return f"{names} `{{{','.join(map(str, action.choices))}}}`"
    return f"{names} `{action.metavar or action.dest.upper()}`"


def _default(action: argparse.Action) -> str:
    if action.required:
        return "required"
    if action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
        return ""
    return f"`{action.default}`"


def cli_reference_markdown() -> str:
    from minattention.app.cli import build_parser

    parser = build_parser()
    lines = [
        "# CLI reference",
        "",
        "*Generated from `minattention.app.cli.build_parser()` when the documentation is built; the same",
        "text as `minattention COMMAND --help`.*",
        "",
        f"{_md(parser.description)}",
        "",
        f"{_md(parser.epilog)} Errors are one line on stderr; `--debug` adds the traceback.",
        "",
    ]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    lines += ["| command | what it does |", "|---|---|"]
    lines += [f"| [`{name}`](#{name}) | {_md(helps.get(name, ''))} |" for name in sub.choices]
    for name, p in sub.choices.items():
        usage = p.format_usage().strip().removeprefix("usage: ")
        lines += ["", f"## `minattention {name}` {{#{name}}}", "", _md(p.description or helps.get(name, "")), "",
                  "```text", usage, "```", "", "| option | default | meaning |", "|---|---|---|"]
        for action in p._actions:
            if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
                continue
            lines.append(f"| {_flags(action)} | {_default(action)} | {_md(action.help or '')} |")
    return "\n".join(lines) + "\n"


def on_files(files, config):
    from mkdocs.structure.files import File

    from minattention.experiments._reference import config_reference_markdown

    for uri, content in (("config-reference.md", config_reference_markdown()),
                         ("cli-reference.md", cli_reference_markdown())):
        files.append(File.generated(config, uri, content=content))
    return files
