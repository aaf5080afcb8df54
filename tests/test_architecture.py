"""The house's shape: the layers and the acyclic packages of pyproject.toml's import-linter
contracts hold, and ``import minattention`` leaves the application layer unimported."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_linter_contracts_are_kept():
    # import-linter's own command on the installed package (the contracts are in pyproject.toml)
    proc = subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command as c; sys.exit(c())"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "2 kept, 0 broken" in proc.stdout, proc.stdout[-2000:]


def test_import_minattention_does_not_import_the_application_layer():
    code = ("import sys, minattention; bad = sorted(m for m in sys.modules if m.startswith('minattention.app')); "
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr


#: The modules allowed to name the paper's arm (issue 25): the arm itself, the paper, the
#: experiments, and the package namespaces that re-export it.
ARM_FILES = ("systems/_arm.py", "paper/", "experiments/", "systems/__init__.py", "__init__.py")
#: Code words of the arm: its class and parameters, its kinematics, its config table and file.
ARM_WORDS = re.compile(r"\b(is_arm|TwoLinkArm|ArmParams|LibmTrigArm|end_effector|inverse_kinematics|elbow|"
                       r"arm_initial_law|L1|L2|arm)\b|arm\.gif")


def _code_words(tree: ast.AST):
    """Identifiers, attribute names and string constants of a module; docstrings and the help
    texts of the command line (``help=``, ``description=``: documentation) left out."""
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            body = getattr(node, "body", [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docstrings.add(id(body[0].value))
        if isinstance(node, ast.keyword) and node.arg in ("help", "description"):
            docstrings.update(id(n) for n in ast.walk(node.value) if isinstance(n, ast.Constant))
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        if isinstance(node, ast.Name):
            yield node.lineno, node.id
        elif isinstance(node, ast.Attribute):
            yield node.lineno, node.attr
        elif isinstance(node, ast.arg):
            yield node.lineno, node.arg
        elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            yield node.lineno, node.name
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            yield node.lineno, node.value


def test_no_module_outside_the_arm_files_names_the_arm_in_its_code():
    """What differs per system is a hook or the Report chosen where the configuration is built:
    no other module's code (docstrings and comments aside) names the arm or tests for it."""
    src = ROOT / "src" / "minattention"
    found = []
    for path in sorted(src.rglob("*.py")):
        rel = path.relative_to(src).as_posix()
        if rel.startswith(ARM_FILES[:3]) or rel in ARM_FILES[3:]:
            continue
        for line, word in _code_words(ast.parse(path.read_text())):
            if ARM_WORDS.search(word):
                found.append(f"{rel}:{line}: {word[:60]!r}")
    assert not found, "\n".join(found)


def test_every_import_inside_a_function_says_why():
    """Imports sit at the top of their module; one inside a function (start-up time, an optional
    dependency, the figure helper's jax-free imports) carries its one-line reason as a comment."""
    src = ROOT / "src" / "minattention"
    silent = []
    for path in sorted(src.rglob("*.py")):
        text = path.read_text()
        lines = text.splitlines()
        for fn in ast.walk(ast.parse(text)):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)) and "#" not in lines[node.end_lineno - 1]:
                        silent.append(f"{path.relative_to(src)}:{node.lineno}: {lines[node.lineno - 1].strip()}")
    assert not silent, "\n".join(sorted(set(silent)))
