"""The benchmark's markdown: machine header and the results table.

A row is a dict with keys problem, batch, solver and, when the solver ran, ``J`` (B,) the
re-scored costs, ``iterations`` (B,), ``time`` (s, whole batch), ``memory_mib``, ``notes``.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import platform
import subprocess

import numpy as np

COLUMNS = ("problem", "batch", "solver", "iterations (median/max)", "final cost (re-scored, mean)",
           "rel. gap to best (max)", "total time", "time per problem", "peak memory", "notes")


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def machine_lines(threads: int | None) -> list[str]:
    """Markdown bullet lines: CPU model, cores, load, Python and library versions, threads."""
    model = "unknown"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        model = next((ln.split(":", 1)[1].strip() for ln in out.splitlines()
                      if ln.startswith("Model name")), model)
    except OSError:
        pass
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    libs = ", ".join(f"{d} {_version(d)}" for d in ("torch", "mpc", "crocoddyl", "numpy"))
    return [
        f"- CPU: {model}, {os.cpu_count()} cores (a shared VM, no GPU); float64",
        f"- load average (1, 5, 15 min) at the start: {load}",
        f"- Python {platform.python_version()}; {libs}",
        f"- threads per solver process: {threads if threads is not None else 'library default'}",
    ]


def _time(seconds: float) -> str:
    if seconds >= 1.0:
        return f"{seconds:.2f} s"
    if seconds >= 1e-3:
        return f"{seconds * 1e3:.3g} ms"
    return f"{seconds * 1e6:.3g} µs"


def add_gaps(rows: list[dict]) -> None:
    """Set ``gap`` = max over members of (J − J_best) / |J_best| within each (problem, batch)."""
    cases: dict[tuple, list[dict]] = {}
    for r in rows:
        if "J" in r:
            cases.setdefault((r["problem"], r["batch"]), []).append(r)
    for group in cases.values():
        best = np.min(np.stack([r["J"] for r in group]), axis=0)
        for r in group:
            r["gap"] = float(np.max((r["J"] - best) / np.abs(best)))


def _cells(r: dict) -> list[str]:
    head = [r["problem"], str(r["batch"]), r["solver"]]
    if "J" not in r:
        return head + ["–"] * 6 + [r.get("notes", "")]
    it = np.asarray(r["iterations"])
    mem = r.get("memory_mib")
    return head + [
        f"{np.median(it):g} / {it.max()}",
        f"{float(np.mean(r['J'])):.10g}",
        f"{r['gap']:.1e}",
        _time(r["time"]),
        _time(r["time"] / r["batch"]),
        "n/a" if mem is None or math.isnan(mem) else f"{mem:.0f} MiB",
        r.get("notes", ""),
    ]


def table(rows: list[dict]) -> str:
    """The markdown results table."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in rows]
    return "\n".join(lines)


def settings_lines(settings: dict[str, str]) -> list[str]:
    """Markdown bullets: each solver's configuration as its adapter describes it."""
    return [f"- {name}: {text}" for name, text in sorted(settings.items())]
