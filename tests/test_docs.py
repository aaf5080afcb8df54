"""The documentation and the command line's self-description: the repository stands alone, the
generated references list every key and option, the template round-trips, progress output."""

from __future__ import annotations

import io
import re
from pathlib import Path

import pytest

from minattention.app.cli import build_parser, main
from minattention.experiments import config_to_dict, experiment_config, load_config
from minattention.experiments import KEY_DOCS, SCHEMA as _SCHEMA, config_reference_markdown, config_template

ROOT = Path(__file__).resolve().parents[1]


def _text_files():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "src").rglob("*.py")),
             *sorted((ROOT / "src").rglob("*.toml")), *sorted((ROOT / "benchmarks").glob("*.py")),
             *sorted((ROOT / "benchmarks").glob("*.md")), *sorted((ROOT / "examples").glob("*.py"))]
    return [f for f in files if f.exists()]


@pytest.mark.parametrize("needle", ["../shared", "NOTES.md", "/work/"])
def test_nothing_points_outside_the_repository(needle):
    hits = [str(f.relative_to(ROOT)) for f in _text_files() if needle in f.read_text(encoding="utf-8")]
    assert not hits, f"{needle!r} in {hits}"


def test_the_paper_is_cited_by_arxiv_id_and_journal():
    for name in ("README.md", "CITATION.cff", "docs/index.md"):
        text = (ROOT / name).read_text(encoding="utf-8")
        assert "1911.10135" in text and "Transactions on Automatic Control" in text, name


def test_relative_links_in_readme_and_docs_exist():
    for f in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", f.read_text(encoding="utf-8")):
            if "://" in target or target.endswith((
                    "config-reference.md", "cli-reference.md")):  # generated when the docs are built
                continue
            assert (f.parent / target).exists(), f"{f.relative_to(ROOT)} links to missing {target}"


# ------------------------------------------------------------------------------ config
@pytest.mark.parametrize("number", [1, 2])
def test_template_round_trips_through_load_config(tmp_path, capsys, number):
    assert main(["config", "--template", "--experiment", str(number)]) == 0
    text = capsys.readouterr().out
    path = tmp_path / "mine.toml"
    path.write_text(text)
    assert config_to_dict(load_config(path)) == config_to_dict(experiment_config(number))
    assert text.count("\n#") > 40  # commented: a line of meaning per key


def test_template_and_reference_cover_every_schema_key():
    template, reference = config_template(), config_reference_markdown()
    for table, (_, checkers) in _SCHEMA.items():
        assert f"[{table}]" in template and f"`[{table}]`" in reference
        for key, check in checkers.items():
            assert f"| `{key}` |" in reference, (table, key)
            assert re.search(rf"^#? ?{re.escape(key)} =", template, re.M), (table, key)
            assert check.desc in reference


def test_every_schema_key_has_a_meaning():
    missing = [f"[{t}] {k}" for t, (_, checkers) in _SCHEMA.items() for k in checkers if k not in KEY_DOCS.get(t, {})]
    assert not missing, f"add a line to experiments/_reference.py KEY_DOCS for {missing}"


# --------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("command", ["reproduce", "solve"])
def test_help_lists_the_options_a_user_needs(capsys, command):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = capsys.readouterr().out
    for flag in ("--optimizer", "--max-iterations", "--tolerance", "--no-figures", "--no-gif", "--method"):
        assert flag in text, flag
    assert "gauss_newton" in text and "L-BFGS)" not in text  # --method no longer claims L-BFGS
    assert "--pause-after" not in text


def test_config_command_needs_template(capsys):
    with pytest.raises(SystemExit) as info:
        main(["config"])
    assert info.value.code == 2 and "--template" in capsys.readouterr().err


def test_cli_reference_lists_every_visible_option():
    import sys

    sys.path.insert(0, str(ROOT / "docs"))
    try:
        import hooks  # docs/hooks.py: imports mkdocs only inside the mkdocs hook itself
    finally:
        sys.path.pop(0)
    text = hooks.cli_reference_markdown()
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        assert f"`minattention {name}`" in text
        for action in p._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help") and action.help != "==SUPPRESS==":
                    assert f"`{flag}`" in text, (name, flag)
    assert "--pause-after" not in text


# ---------------------------------------------------------------------------- progress
def test_progress_is_a_bar_on_a_terminal_and_lines_in_a_log():
    from minattention._progress import Reporter

    log = io.StringIO()
    rep = Reporter(log, tty=False)
    with rep.steps("[x] figures", 3) as done:
        for name in ("a", "b", "c"):
            done(name)
    lines = log.getvalue().splitlines()
    assert lines[0].startswith("[x] figures 1/3 a (") and "ETA" in lines[0]
    assert lines[-1].startswith("[x] figures: 3 of 3 done in") and "\r" not in log.getvalue()

    term = io.StringIO()
    rep = Reporter(term, tty=True)
    with rep.steps("[x] figures", 2) as done:
        done("a")
        done("b")
    out = term.getvalue()
    assert out.count("\r") == 3 and "[############------------]  1/2 a" in out.replace(" 1/2", "  1/2")
    assert out.endswith("done in 0.0 s\n") or "done in" in out.splitlines()[-1]

    quiet = io.StringIO()
    with Reporter(quiet, quiet=True).steps("x", 1) as done:
        done("a")
    assert quiet.getvalue() == ""
