"""The scaling report's data: every scaling job's results.json read, medians over the jobs of a
point, and the points of one axis (n, N or B)."""

from __future__ import annotations

import json
import statistics
from collections import defaultdict
from pathlib import Path

from torch_ilqr.experiment.scaling.measure import KINDS

LABELS = {"fom": "FOM", "bt": "BT", "lqgbt": "LQG-BT"}
CLOCKS = {"wall": "_s", "cpu": "_cpu_s"}  # field suffix of each clock
NUMERIC = tuple(f"{stem}{suffix}" for stem in (
    "per_iteration", "path", "solve", "setup", "project", "initial", "build", "fom_eval")
                for suffix in CLOCKS.values()) + (
    "peak_rss_gb", "baseline_rss_gb", "fom_cost", "cost", "rom_cost", "iterations",
    "iterations_done", "iterations_max", "wall_s", "cpu_s")


def read_points(dirs) -> list[dict]:
    """One row per point: {"n", "N", "B", "r", "jobs", "load", kind: aggregated record}."""
    jobs = defaultdict(list)
    for d in dirs:
        for path in sorted(Path(d).rglob("results.json")):
            res = json.loads(path.read_text())
            if "point" not in res or "paths" not in res:
                continue
            p = res["point"]
            jobs[(p["n"], p["N"], p["B"], p["r"])].append(res)
    rows = []
    for (n, N, B, r), results in sorted(jobs.items()):
        row = {"n": n, "N": N, "B": B, "r": r, "jobs": len(results),
               "load": [res["environment"]["load_average"][0] for res in results],
               "threads": sorted({res["point"].get("threads") for res in results}, key=str)}
        for kind in KINDS:
            recs = [res["paths"][kind] for res in results if kind in res["paths"]]
            if recs:
                row[kind] = aggregate(recs)
        rows.append(row)
    return rows


# fields that describe a solve's end: medians over the runs that converged, where any did
AT_CONVERGENCE = tuple(f"{stem}{suffix}" for stem in ("path", "solve")
                       for suffix in CLOCKS.values()) + (
    "fom_cost", "cost", "rom_cost", "iterations", "iterations_max")


def aggregate(recs: list[dict]) -> dict:
    """One point's path over its jobs: medians of the numeric fields over the timing (not
    profiled) runs, the AT_CONVERGENCE ones over the runs that converged when any did;
    ``complete`` (some run converged), ``complete_runs``, ``stopped`` (the runs that did not:
    status, wall_s, cpu_s, iterations_done) and the profile of a profiled run."""
    timing = [r for r in recs if not r.get("profiled")]
    done = [r for r in timing if r.get("complete")]
    out = {"runs": len(timing), "status": sorted({r["status"] for r in timing}),
           "complete": bool(done), "complete_runs": len(done),
           "stopped": [{k: r.get(k) for k in ("status", "wall_s", "cpu_s", "iterations_done")}
                       for r in timing if not r.get("complete")],
           "profile": next((r["profile"] for r in recs if r.get("profile")), None)}
    for key in NUMERIC:
        pool = done if done and key in AT_CONVERGENCE else timing
        vals = [float(r[key]) for r in pool if isinstance(r.get(key), (int, float))
                and not isinstance(r.get(key), bool)]
        out[key] = statistics.median(vals) if vals else None
    return out


def axis(rows, name: str, n_ref: int, N_ref: int) -> list[dict]:
    keep = {"n": lambda r: r["N"] == N_ref and r["B"] == 1,
            "N": lambda r: r["n"] == n_ref and r["B"] == 1,
            "B": lambda r: r["n"] == n_ref and r["N"] == N_ref}[name]
    return sorted((r for r in rows if keep(r)), key=lambda r: r[name])
