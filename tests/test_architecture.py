"""The wall between the core and the experiment kit, checked in a fresh interpreter and in the
sources; the entry points stay a page or less."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "torch_ilqr"
FORBIDDEN = ("hydra", "omegaconf", "tensorboard", "torch.utils.tensorboard")
CORE = sorted(p for p in PACKAGE.rglob("*.py") if "experiment" not in p.relative_to(PACKAGE).parts)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("path", CORE, ids=lambda p: str(p.relative_to(REPO)))
def test_core_sources_import_no_config_or_logging_framework(path):
    bad = {n for n in _imports(path) if n.split(".")[0] in ("hydra", "omegaconf", "tensorboard")
           or n.startswith("torch.utils.tensorboard") or n.startswith("torch_ilqr.experiment")}
    # logger.py forwards moved names to the kit lazily, inside a function: allowed
    if path.name == "logger.py":
        bad.discard("torch_ilqr.experiment")
    assert not bad, f"{path.name} imports {sorted(bad)}"


def test_importing_the_whole_core_loads_no_framework():
    mods = [".".join(p.relative_to(REPO).with_suffix("").parts) for p in CORE]
    mods = [m.removesuffix(".__init__") for m in mods]
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods) +
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN[:3]!r} "
            "or m.startswith('torch.utils.tensorboard') or m.startswith('torch_ilqr.experiment'))\n"
            "print(bad); assert not bad, bad\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_old_logger_names_still_work():
    from torch_ilqr.experiment.tensorboard import TensorBoardLogger
    from torch_ilqr.logger import TensorBoardLogger as Old

    assert Old is TensorBoardLogger


@pytest.mark.parametrize("path", sorted((REPO / "experiments").glob("*.py")),
                         ids=lambda p: p.name)
def test_entry_points_are_thin(path):
    text = path.read_text()
    assert len(text.splitlines()) <= 60, f"{path.name} is more than a page"
    defs = [n for n in ast.parse(text).body if isinstance(n, (ast.FunctionDef, ast.ClassDef))]
    assert len(defs) <= 1, f"{path.name} defines {[d.name for d in defs]}"
