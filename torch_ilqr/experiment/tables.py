"""Markdown tables of the apps' reports: one number format, one table layout."""

from __future__ import annotations

import math
from functools import partial


def format_value(v, digits: int = 4, infinite: str | None = None) -> str:
    """A table cell: None "–", bools yes/no, ints as is, floats with ``digits`` significant
    digits; a non-finite float as ``infinite`` when given (e.g. "∞ (blew up)"), else "inf"."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isfinite(v):
            return f"{v:.{digits}g}"
        return infinite if infinite is not None else str(v)
    return str(v)


# a cost cell of the controller tables: a non-finite cost means the ROM or plant blew up
cost_cell = partial(format_value, infinite="∞ (blew up)")


def markdown_table(head: list[str], body: list[list[str]]) -> list[str]:
    """Lines of a markdown table with header ``head`` and rows ``body``."""
    return (["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            + ["| " + " | ".join(row) + " |" for row in body])


def gap(value: float, best: float | None) -> str:
    """value relative to a reference (e.g. the FOM-iLQR cost), as '+x.x %'."""
    if best is None or not math.isfinite(value):
        return "–"
    return f"{100.0 * (value / best - 1.0):+.1f} %"
