"""Turn a Hydra multirun into a CSV, a markdown table and a plot.

python experiments/summarize.py multirun/burgers_closed_loop/2026-12-14_12-00-00 \
    [--x rom.order] [--group rom.method] [--y "{rom.method}.fom_cost"]

The job list is the sweep's own (its ``multirun.yaml``), matched to the job folders by their
``.hydra/overrides.yaml``: every job is one row of ``summary.csv`` with a ``status``, ``ok``
(results.json says it finished), ``failed`` (it raised) or ``missing`` (never started, or
killed before it wrote results).  ``{rom.method}`` in ``--y`` is the row's value; a job run
with ``rom.method=both`` gives one point per method (``bt.fom_cost``, ``lqgbt.fom_cost``).
Writes ``summary.csv``, ``summary.md`` (mean ± std over the other overrides, e.g. seeds) and
``summary.png`` into the sweep dir.  A metric that resolves to nothing is an error that names
the keys there are.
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

STATUSES = ("ok", "failed", "missing")


class SummaryError(ValueError):
    """The sweep cannot be summarized as asked (no jobs, or the metric is nowhere)."""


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


def _load_yaml(path: Path):
    return yaml.safe_load(path.read_text()) if path.exists() else None


def _key(overrides, exclude=()) -> frozenset:
    """A job's identity: its overrides as a set, without the excluded keys (resume)."""
    return frozenset(o for o in overrides if o.partition("=")[0].lstrip("+~") not in exclude)


def expected_jobs(sweep_dir: Path) -> tuple[list[list[str]] | None, tuple[str, ...]]:
    """The override lists of every job the sweep launches (None without multirun.yaml or for
    a sweeper other than Hydra's basic one) and the keys left out of the job folder names."""
    cfg = _load_yaml(sweep_dir / "multirun.yaml")
    if not cfg:
        return None, ()
    hydra = cfg.get("hydra", {})
    exclude = tuple(hydra.get("job", {}).get("config", {}).get("override_dirname", {})
                    .get("exclude_keys", []) or ())
    sweeper = hydra.get("sweeper", {}) or {}
    if "basic_sweeper" not in str(sweeper.get("_target_", "basic_sweeper")):
        return None, exclude
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = [f"{k}={v}" for k, v in (sweeper.get("params") or {}).items()]
    parsed = OverridesParser.create().parse_overrides(params + list(hydra["overrides"]["task"]))
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch], exclude


def job_status(job: Path | None) -> tuple[str, dict, str]:
    """(status, results, note) of one job folder (None: it was never created)."""
    if job is None:
        return "missing", {}, "never started"
    path = job / "results.json"
    if not path.exists():
        return "missing", {}, "started but wrote no results.json (killed or still running)"
    try:
        results = json.loads(path.read_text())
    except ValueError as exc:
        return "missing", {}, f"unreadable results.json ({exc})"
    if not isinstance(results, dict):
        return "missing", {}, "results.json is not an object"
    if results.get("status") == "failed":
        return "failed", results, results.get("error", "")
    if results.get("status") == "running":
        return "missing", results, "results.json says running (killed before the end)"
    return "ok", results, ""


def read_jobs(sweep_dir: Path) -> list[dict]:
    """One row per job of the sweep: job, status, note, the composed config, the overrides,
    then the results (the key ``result_keys`` lists which keys came from results.json)."""
    sweep_dir = Path(sweep_dir)
    folders = {}
    for overrides_file in sorted(sweep_dir.glob("**/.hydra/overrides.yaml")):
        folders[overrides_file.parent.parent] = _load_yaml(overrides_file) or []
    expected, exclude = expected_jobs(sweep_dir)
    by_key = {_key(o, exclude): job for job, o in folders.items()}
    if expected is None:
        print(f"note: no basic-sweeper multirun.yaml in {sweep_dir}; summarizing the "
              f"{len(folders)} job folders found", file=sys.stderr)
        expected = list(folders.values())
    rows = []
    for overrides in expected:
        job = by_key.pop(_key(overrides, exclude), None)
        status, results, note = job_status(job)
        row = {"job": str(job.relative_to(sweep_dir)) if job else " ".join(overrides),
               "status": status, "note": note}
        # the composed config first (a group choice such as rom=bt sets rom.method), then the
        # overrides as typed, then the job's measurements
        if job is not None:
            row.update(flatten(_load_yaml(job / ".hydra" / "config.yaml") or {}))
        for item in overrides:
            key, _, value = item.partition("=")
            row[key.lstrip("+~")] = yaml.safe_load(value)
        measured = flatten(results)
        own = measured.pop("status", None)
        if own not in (None, *STATUSES):
            measured["result_status"] = own  # e.g. the low-dimensional apps' solver status
        row.update(measured)
        row["status"] = status
        row["result_keys"] = [k for k in measured if k != "traceback"]
        rows.append(row)
    for job in by_key.values():
        print(f"note: {job} is not a job of this sweep's multirun.yaml; left out",
              file=sys.stderr)
    return rows


def _number(v) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def resolve_metric(row: dict, template: str, group: str | None = None) -> list[tuple]:
    """[(group value, value)] of ``template`` in a row: ``{rom.method}.fom_cost`` is
    row['bt.fom_cost'] for rom.method = bt; for a value with no such key (rom.method = both)
    every key the template matches with the placeholder as one dotted part (bt, lqgbt)."""
    fields = re.findall(r"\{([^}]+)\}", template)
    key = re.sub(r"\{([^}]+)\}", lambda m: str(row.get(m.group(1), m.group(0))), template)
    if key in row:
        return [(row.get(group), row[key])]
    if fields != [group] or group is None:
        return []
    pattern = re.compile("^" + re.escape(template).replace(re.escape("{" + group + "}"),
                                                           "([^.]+)") + "$")
    return [(m.group(1), row[k]) for k in row.get("result_keys", row)
            if (m := pattern.match(k))]


def aggregate(rows: list[dict], x: str, group: str, y: str) -> list[dict]:
    """Mean and std of y per (group, x) over the remaining overrides (e.g. seeds), ok jobs."""
    cells = defaultdict(list)
    for row in rows:
        if row.get("status") != "ok":
            continue
        if row.get(x) is None:
            continue
        for g, v in resolve_metric(row, y, group):
            if (v := _number(v)) is not None:
                cells[(g, row.get(x))].append(v)
    out = []
    for (g, xv), values in sorted(cells.items(), key=lambda kv: (str(kv[0][0]), kv[0][1] or 0)):
        std = statistics.stdev(values) if len(values) > 1 else 0.0
        out.append({group: g, x: xv, "mean": statistics.fmean(values), "std": std,
                    "runs": len(values)})
    return out


def counts_line(rows: list[dict]) -> str:
    """'4 jobs: 2 ok, 1 failed, 1 missing.'"""
    n = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    return f"{len(rows)} jobs: {n['ok']} ok, {n['failed']} failed, {n['missing']} missing."


def available_keys(rows: list[dict]) -> list[str]:
    """The numeric results keys of the ok jobs (what --y may name)."""
    keys = dict.fromkeys(k for r in rows if r["status"] == "ok" for k in r["result_keys"]
                         if _number(r.get(k)) is not None)
    return list(keys)


def write_outputs(sweep_dir: Path, rows: list[dict], x: str, group: str, y: str) -> dict:
    """summary.csv (every job), summary.md and summary.png; SummaryError when y gives no
    number for any ok job."""
    if not rows:
        raise SummaryError(f"no jobs in {sweep_dir} (no multirun.yaml and no job folders)")
    columns = list(dict.fromkeys(k for row in rows for k in row if k != "result_keys"))
    with open(sweep_dir / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    table = aggregate(rows, x, group, y)
    md = [f"# Sweep summary: {y} by {group} and {x}", "", f"| {group} | {x} | mean | std | runs |",
          "|---|---|---|---|---|"]
    md += [f"| {r[group]} | {r[x]} | {r['mean']:.6g} | {r['std']:.3g} | {r['runs']} |"
           for r in table]
    md += ["", counts_line(rows)]
    md += [f"- {r['status']}: `{r['job']}`: {r['note']}" for r in rows if r["status"] != "ok"]
    (sweep_dir / "summary.md").write_text("\n".join(md) + "\n")
    if not table:
        keys = available_keys(rows)
        shown = ", ".join(keys[:60]) + (f", ... ({len(keys)} in all)" if len(keys) > 60 else "")
        raise SummaryError(f"--y {y!r} (with --group {group!r}, --x {x!r}) resolves to no number "
                           f"in any ok job ({counts_line(rows)[:-1]}); numeric results keys: "
                           f"{shown or 'none'}")
    _plot(sweep_dir / "summary.png", table, rows, x, group, y)
    return {"rows": len(rows), "table": table,
            **{s: sum(r["status"] == s for r in rows) for s in STATUSES}}


def _plot(path: Path, table: list[dict], rows: list[dict], x: str, group: str, y: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    for g in dict.fromkeys(r[group] for r in table):
        pts = [r for r in table if r[group] == g]
        ax.errorbar([r[x] for r in pts], [r["mean"] for r in pts],
                    yerr=[r["std"] for r in pts], marker="o", capsize=3, label=str(g))
    metric = re.sub(r"\{[^}]+\}\.?", "", y).strip(".") or y
    ax.set_xlabel(x)
    ax.set_ylabel(metric)
    ax.set_title(f"{metric} by {group} ({counts_line(rows)[:-1]})", fontsize=9)
    if all(isinstance(r[x], int) and not isinstance(r[x], bool) for r in table):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if all(r["mean"] > 0 for r in table):
        ax.set_yscale("log")
    ax.legend(title=group)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--x", default="rom.order")
    parser.add_argument("--group", default="rom.method")
    parser.add_argument("--y", default="{rom.method}.fom_cost")
    args = parser.parse_args(argv)
    try:
        write_outputs(args.sweep_dir, read_jobs(args.sweep_dir), args.x, args.group, args.y)
    except SummaryError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print((args.sweep_dir / "summary.md").read_text())
    return 0
