"""The library's layers, derived from the sources: module-level imports run from a lower layer to
a higher one only, and form no cycle (docs/architecture.md states the same order).  A
function-level import is an explicit, lazy exception and is not counted."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "torch_ilqr"

# lowest first; a module may import its own layer and the layers below it
LAYERS = [
    {"_internal"},
    {"costs", "systems"},
    {"dynamics", "reduction"},
    {"lq"},
    {"solvers"},
    {"control"},
    {"problems", "problems_fem", "plotting", "logger"},
    {"torch_ilqr"},  # the package's own __init__: the public names
    {"experiment"},
]
RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _is_module(name: str) -> bool:
    return name in MODULES


def module_imports(path: Path) -> set[str]:
    """torch_ilqr modules imported at module level (``from torch_ilqr import x`` counts x when
    x is a module, else the package)."""
    found = set()
    body = ast.parse(path.read_text()).body
    nodes = [n for node in body for n in ([node] + (node.body + node.orelse
                                                    if isinstance(node, (ast.If, ast.Try))
                                                    else []))]
    for node in nodes:
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "torch_ilqr"}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] == "torch_ilqr":
            subs = {f"{node.module}.{a.name}" for a in node.names}
            modules = {s for s in subs if _is_module(s)}
            found |= modules or {node.module}
            if len(modules) < len(subs):
                found.add(node.module)
    return found


def layer_of(module: str) -> str:
    parts = module.split(".")
    return "torch_ilqr" if len(parts) == 1 else parts[1]


def test_every_module_is_in_a_layer():
    unknown = sorted({layer_of(m) for m in MODULES} - set(RANK))
    assert not unknown, f"modules outside the documented layers: {unknown}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_layers(module):
    mine = RANK[layer_of(module)]
    upward = sorted(t for t in module_imports(MODULES[module]) if RANK[layer_of(t)] > mine)
    assert not upward, f"{module} (layer {mine}) imports higher layers: {upward}"


def test_no_import_cycles():
    graph = {m: {t for t in module_imports(p) if t in MODULES and t != m}
             for m, p in MODULES.items()}
    # a package's __init__ importing its own submodules is not a cycle with them
    for m in graph:
        graph[m] = {t for t in graph[m] if not t.startswith(m + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycle = stack[stack.index(t):] + [t]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_moved_modules_keep_their_old_paths():
    from torch_ilqr._internal.moved import MOVED

    for old, new in MOVED.items():
        assert importlib.import_module(f"torch_ilqr.{old}") is \
            importlib.import_module(f"torch_ilqr.{new}")
    assert not list(PACKAGE.glob("[a-z]*.py")) or {p.stem for p in PACKAGE.glob("*.py")} <= {
        "__init__", "problems", "problems_fem", "plotting", "logger"}
