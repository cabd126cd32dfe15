"""The documentation's Python examples run as printed.

Every ```python block of README.md runs, in order, in one namespace (so later blocks may use
earlier names).  In docs/*.md only the blocks marked runnable run (each page in its own
namespace): their pages are mostly fragments that name the page's context.  Markers, an HTML
comment on the line just above the opening fence:

    <!-- test: run -->              a docs/*.md block that runs
    <!-- test: skip (reason) -->    a README.md block that is too slow for CI (say why)
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
MARK = re.compile(r"<!--\s*test:\s*(run|skip)\b[^>]*-->\s*$")


def python_blocks(path: Path) -> list[tuple[int, str | None, str]]:
    """(line of the fence, marker 'run' / 'skip' / None, code) of each ```python block."""
    text = path.read_text(encoding="utf-8")
    blocks = []
    for m in FENCE.finditer(text):
        before = text[: m.start()].rstrip("\n").rsplit("\n", 1)[-1]
        mark = MARK.search(before)
        blocks.append((text.count("\n", 0, m.start()) + 1, mark and mark.group(1), m.group(1)))
    return blocks


def run_blocks(path: Path, blocks) -> None:
    namespace = {"__name__": f"doc:{path.name}"}
    for line, _, code in blocks:
        try:
            exec(compile(code, f"{path.relative_to(ROOT)}:{line}", "exec"), namespace)
        except Exception as err:  # name the block that failed
            where = f"{path.relative_to(ROOT)}, block at line {line}"
            raise AssertionError(f"{where}: {err!r}") from err


def test_markers_are_understood():
    """A misspelt marker would silently change which blocks run."""
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for comment in re.findall(r"<!--\s*test:[^>]*-->", path.read_text(encoding="utf-8")):
            assert MARK.search(comment), f"{path.name}: unknown marker {comment}"


def test_readme_examples_run():
    blocks = [b for b in python_blocks(ROOT / "README.md") if b[1] != "skip"]
    assert blocks, "README.md has no python example left to run"
    run_blocks(ROOT / "README.md", blocks)


DOC_PAGES = [p for p in sorted((ROOT / "docs").glob("*.md"))
             if any(mark == "run" for _, mark, _ in python_blocks(p))]


@pytest.mark.skipif(not DOC_PAGES, reason="no docs/*.md block is marked <!-- test: run -->")
@pytest.mark.parametrize("path", DOC_PAGES, ids=[p.name for p in DOC_PAGES])
def test_marked_docs_examples_run(path):
    run_blocks(path, [b for b in python_blocks(path) if b[1] == "run"])
