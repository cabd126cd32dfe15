"""Turn a Hydra multirun into a CSV, a markdown table and a plot.

python experiments/summarize.py multirun/burgers_closed_loop/2026-12-14_12-00-00 \
    [--x rom.order] [--group rom.method] [--y "{rom.method}.fom_cost"]

Reads every ``*/results.json`` with the ``.hydra/overrides.yaml`` beside it; failed jobs are
listed with their error.  Writes ``summary.csv``, ``summary.md`` and ``summary.png`` into the
sweep dir (mean ± std over seeds in the markdown).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import statistics
import sys
from collections import defaultdict
from pathlib import Path

import yaml


def flatten(tree, prefix: str = "") -> dict:
    """Scalars of a nested dict under dotted keys (lists and their contents are skipped)."""
    out = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, (int, float, str, bool)) or value is None:
            out[name] = value
    return out


def read_jobs(sweep_dir: Path) -> list[dict]:
    rows = []
    for path in sorted(sweep_dir.rglob("results.json")):
        job = path.parent
        overrides_file = job / ".hydra" / "overrides.yaml"
        overrides = yaml.safe_load(overrides_file.read_text()) if overrides_file.exists() else []
        row = {"job": str(job.relative_to(sweep_dir))}
        # the composed config first (a group choice such as rom=bt sets rom.method), then the
        # overrides as typed, then the job's measurements
        config_file = job / ".hydra" / "config.yaml"
        if config_file.exists():
            row.update(flatten(yaml.safe_load(config_file.read_text()) or {}))
        for item in overrides or []:
            key, _, value = item.partition("=")
            row[key.lstrip("+~")] = yaml.safe_load(value)
        results = json.loads(path.read_text())
        row.update(flatten(results))
        row.setdefault("status", "ok")
        rows.append(row)
    return rows


def _number(v) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, (int, float)):
        return float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def resolve_metric(row: dict, template: str):
    """``{rom.method}.fom_cost`` -> row['bt.fom_cost'] for a row with rom.method = bt."""
    key = re.sub(r"\{([^}]+)\}", lambda m: str(row.get(m.group(1), m.group(0))), template)
    return row.get(key)


def aggregate(rows: list[dict], x: str, group: str, y: str) -> list[dict]:
    """Mean and std of y per (group, x) over the remaining overrides (e.g. seeds)."""
    cells = defaultdict(list)
    for row in rows:
        v = _number(resolve_metric(row, y))
        if v is not None and row.get("status") != "failed":
            cells[(row.get(group), row.get(x))].append(v)
    out = []
    for (g, xv), values in sorted(cells.items(), key=lambda kv: (str(kv[0][0]), kv[0][1] or 0)):
        std = statistics.stdev(values) if len(values) > 1 else 0.0
        out.append({group: g, x: xv, "mean": statistics.fmean(values), "std": std,
                    "runs": len(values)})
    return out


def write_outputs(sweep_dir: Path, rows: list[dict], x: str, group: str, y: str) -> dict:
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with open(sweep_dir / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    table = aggregate(rows, x, group, y)
    failed = [r for r in rows if r.get("status") == "failed"]
    md = [f"# Sweep summary: {y} by {group} and {x}", "", f"| {group} | {x} | mean | std | runs |",
          "|---|---|---|---|---|"]
    md += [f"| {r[group]} | {r[x]} | {r['mean']:.6g} | {r['std']:.3g} | {r['runs']} |"
           for r in table]
    md += ["", f"{len(rows)} jobs, {len(failed)} failed."]
    md += [f"- failed: `{r['job']}`: {r.get('error', '')}" for r in failed]
    (sweep_dir / "summary.md").write_text("\n".join(md) + "\n")
    if table:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
        for g in dict.fromkeys(r[group] for r in table):
            pts = [r for r in table if r[group] == g]
            ax.errorbar([r[x] for r in pts], [r["mean"] for r in pts],
                        yerr=[r["std"] for r in pts], marker="o", capsize=3, label=str(g))
        ax.set_xlabel(x)
        ax.set_ylabel(y.replace("{" + group + "}", group))
        if all(r["mean"] > 0 for r in table):
            ax.set_yscale("log")
        ax.legend(title=group)
        fig.savefig(sweep_dir / "summary.png", dpi=120)
        plt.close(fig)
    return {"rows": len(rows), "failed": len(failed), "table": table}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--x", default="rom.order")
    parser.add_argument("--group", default="rom.method")
    parser.add_argument("--y", default="{rom.method}.fom_cost")
    args = parser.parse_args(argv)
    rows = read_jobs(args.sweep_dir)
    if not rows:
        print(f"no */results.json under {args.sweep_dir}", file=sys.stderr)
        return 1
    info = write_outputs(args.sweep_dir, rows, args.x, args.group, args.y)
    print((args.sweep_dir / "summary.md").read_text())
    return 0 if info["rows"] > info["failed"] else 1
