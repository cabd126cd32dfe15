"""Sizes of the library's code: no module over MAX_MODULE_LINES lines and no function (its
nested functions included) over MAX_FUNCTION_LINES.  The aim is ~500 and ~100; the margin
lets a module or function grow a little before it must be split."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torch_ilqr"
MODULES = sorted(PACKAGE.rglob("*.py"))
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 120


def _name(path: Path) -> str:
    return str(path.relative_to(PACKAGE.parent))


def function_lengths(source: str) -> dict[str, int]:
    """{qualified name: lines from its ``def`` (or first decorator) to its last line}."""
    lengths = {}

    def visit(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = prefix
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}."
                if not isinstance(child, ast.ClassDef):
                    start = min([child.lineno] + [d.lineno for d in child.decorator_list])
                    lengths[name[:-1]] = child.end_lineno - start + 1
            visit(child, name)

    visit(ast.parse(source), "")
    return lengths


def test_function_lengths_counts_nested_functions_and_decorators():
    source = "@dec\ndef f():\n    def g():\n        pass\n    return g\n"
    assert function_lengths(source) == {"f": 5, "f.g": 2}


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_module_size(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_MODULE_LINES, (
        f"{_name(path)} has {lines} lines (at most {MAX_MODULE_LINES}): split it by role")


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_function_sizes(path):
    long = {name: n for name, n in function_lengths(path.read_text()).items()
            if n > MAX_FUNCTION_LINES}
    assert not long, f"{_name(path)}: functions over {MAX_FUNCTION_LINES} lines: {long}"
