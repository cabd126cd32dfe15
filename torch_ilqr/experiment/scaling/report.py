"""The scaling report: tables, power-law fits, break-even and largest n across scaling sweeps.

python experiments/scaling_report.py multirun/scaling/<n sweep> [<N sweep> <B sweep> ...] \
    [--out DIR] [--n-ref 101] [--N-ref 500] [--limit 600]

Reads every results.json below the given dirs that has a "point" (jobs of
experiments/scaling.py), takes medians over jobs of the same point (e.g. seed=0,1,2), and
writes into --out (default: the first dir):

    scaling.md          tables (n, N and B axes), exponents, break-even n, largest n, profile
    scaling_fits.json   the same numbers, machine-readable
    scaling_n.png       log-log: FOM iLQR, BT / LQG-BT set-up and ROM iLQR against n; memory
    scaling_N.png, scaling_batch.png
    tb/                 those figures and every series as scalars (step = n, N or B)

Axes: the n axis is every point with N = --N-ref and B = 1, the N axis n = --n-ref and B = 1,
the B axis n = --n-ref and N = --N-ref.  Fits are least squares of log t on log x; a time that
did not run to convergence (stopped at the limit) is shown as a lower bound and never fitted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from torch_ilqr.experiment.scaling.fitting import (
    PowerFit,
    bracketed_crossings,
    crossing,
    power_law_fit,
)
from torch_ilqr.experiment.scaling.measure import KINDS
from torch_ilqr.experiment.tables import format_value, markdown_table

LABELS = {"fom": "FOM", "bt": "BT", "lqgbt": "LQG-BT"}
THESIS = ("Sec. 2.2.1: O(N (n^2.4 + m^2.4)) per iteration (\"state of the art\" matrix "
          "multiplication and inversion); Sec. 1.2.1: per-iteration time \"increases "
          "quadratically\" with the dimension")
CLOCKS = {"wall": "_s", "cpu": "_cpu_s"}  # field suffix of each clock
NUMERIC = tuple(f"{stem}{suffix}" for stem in (
    "per_iteration", "path", "solve", "setup", "project", "initial", "build", "fom_eval")
                for suffix in CLOCKS.values()) + (
    "peak_rss_gb", "baseline_rss_gb", "fom_cost", "cost", "rom_cost", "iterations",
    "iterations_done", "iterations_max", "wall_s", "cpu_s")


def cell(v) -> str:
    """A table cell of this report: 3 significant digits."""
    return format_value(v, 3)


# -- reading --------------------------------------------------------------------------------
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


# -- series ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Series:
    """A timing of one path: the record field ``stem`` + the clock's suffix (``_s`` wall,
    ``_cpu_s`` CPU); ``complete``: only where the path ran to convergence."""

    kind: str
    stem: str
    complete: bool
    label: str

    def field(self, clock: str) -> str:
        return self.stem + CLOCKS[clock]


def _series() -> dict[str, Series]:
    out = {"fom_per_iteration": Series("fom", "per_iteration", False, "FOM iLQR, per iteration"),
           "fom_total": Series("fom", "path", True, "FOM iLQR, to convergence")}
    for kind, gramians in (("bt", "Lyapunov"), ("lqgbt", "Riccati")):
        name = LABELS[kind]
        out.update({
            f"{kind}_setup": Series(kind, "setup", False, f"{name} set-up ({gramians} + SVD)"),
            f"{kind}_rom_per_iteration": Series(kind, "per_iteration", False,
                                                f"ROM iLQR ({name}), per iteration"),
            f"{kind}_rom_total": Series(kind, "solve", True,
                                        f"ROM iLQR ({name}), to convergence"),
            f"{kind}_path": Series(kind, "path", True,
                                   f"{name} path: set-up + projection + ROM iLQR")})
    return out


SERIES = _series()
MEMORY = {kind: f"{LABELS[kind]} path peak RSS" for kind in KINDS}
# the thesis's statements (or the textbook count where it states none), per axis and series
CLAIMS = {
    "n": {"fom_per_iteration": "n^2.4 (Sec. 2.2.1); \"quadratic\" (Sec. 1.2.1)",
          "bt_rom_per_iteration": "n^0 (r fixed)", "lqgbt_rom_per_iteration": "n^0 (r fixed)",
          "bt_setup": "– (dense Lyapunov: n^3)", "lqgbt_setup": "– (dense Riccati: n^3)"},
    "N": {"fom_per_iteration": "N^1", "bt_rom_per_iteration": "N^1",
          "lqgbt_rom_per_iteration": "N^1",
          "fom_total": "N^1 to N^2 (1 to O(N) iterations, Secs. 2.2.1, 2.4.2)"},
    "B": {"bt_rom_per_iteration": "– (B^1 for B separate solves)"},
}


def value(row, kind: str, key: str, complete: bool = False):
    rec = row.get(kind)
    if rec is None or rec.get(key) is None:
        return None
    if complete and not rec["complete"]:
        return None
    return rec[key]


def series(rows, x: str, name: str, clock: str = "wall") -> tuple[list[float], list[float]]:
    """(x values, times) of a SERIES name, or (x, GB) of a MEMORY kind; positive values only."""
    if name in MEMORY:
        pts = [(r[x], value(r, name, "peak_rss_gb")) for r in rows]
    else:
        sr = SERIES[name]
        pts = [(r[x], value(r, sr.kind, sr.field(clock), sr.complete)) for r in rows]
    pts = [(a, b) for a, b in pts if b is not None and b > 0]
    return [a for a, _ in pts], [b for _, b in pts]


def fits_for(rows, x: str, names, clock: str = "wall") -> dict:
    """Fits of each series over all its points ("all"), its 3 largest x ("largest_3", with 4+
    points) and its last two ("last_2": the local exponent, with 3+ points)."""
    out = {}
    for name in names:
        xs, ts = series(rows, x, name, clock)
        if len(set(xs)) < 2:
            continue
        entry = {"all": power_law_fit(xs, ts)}
        if len(xs) > 3:
            entry["largest_3"] = power_law_fit(xs[-3:], ts[-3:])
        if len(xs) > 2:
            entry["last_2"] = power_law_fit(xs[-2:], ts[-2:])
        out[name] = entry
    return out


# -- the analyses ---------------------------------------------------------------------------
def break_even(rows, fits: dict, clock: str = "wall") -> dict:
    """FOM iLQR to convergence against each reduce-then-solve path (set-up included): the
    speed-up at each n where both converged, crossings between measured points, and where
    the power-law fits of the two totals cross (with its 68 % interval)."""
    out = {}
    key = "path" + CLOCKS[clock]
    for kind in ("bt", "lqgbt"):
        both = [r for r in rows if value(r, "fom", key, True) and value(r, kind, key, True)]
        ns = [r["n"] for r in both]
        tf = [r["fom"][key] for r in both]
        tr = [r[kind][key] for r in both]
        entry = {"n": ns, "fom_s": tf, "rom_path_s": tr,
                 "speedup": [a / b for a, b in zip(tf, tr, strict=True)],
                 "measured_crossings": bracketed_crossings(ns, tf, tr) if ns else []}
        if "fom_total" in fits and f"{kind}_path" in fits:
            entry["fit_crossing"] = crossing(fits["fom_total"]["all"], fits[f"{kind}_path"]["all"])
        out[kind] = entry
    return out


def largest_n(rows, fits: dict, limit: float) -> dict:
    """Per path: the largest measured n at which every run converged within ``limit`` wall
    seconds (model assembly included), the larger n where some or none did (and why), and the
    n at which each clock's fitted time reaches the limit (``fitted_n_at_limit``)."""
    out = {}
    for kind in KINDS:
        ok, not_ok = [], []
        for r in rows:
            rec = r.get(kind)
            if rec is None or rec["runs"] == 0:
                continue
            total = (rec.get("build_s") or 0) + (rec.get("path_s") or 0)
            made_it = rec["complete"] and not rec["stopped"] and total <= limit
            (ok if made_it else not_ok).append((r["n"], rec, total))
        best = max((n for n, _, _ in ok), default=None)
        above = [(n, rec, t) for n, rec, t in not_ok if best is None or n > best]
        entry = {"largest_ok": best, "smallest_not_ok": min((n for n, _, _ in above),
                                                            default=None),
                 "not_ok": {n: {"converged_runs": rec["complete_runs"], "runs": rec["runs"],
                                "converged_total_s": t if rec["complete"] else None,
                                "stopped": rec["stopped"], "peak_rss_gb": rec["peak_rss_gb"]}
                            for n, rec, t in above}}
        for clock, by_clock in fits.items():
            n_fit = fitted_n_at_limit(rows, by_clock, kind, limit, clock)
            if n_fit is not None:
                entry[f"fitted_n_at_limit_{clock}"] = n_fit
        out[kind] = entry
    return out


def _asymptotic(entry: dict) -> PowerFit:
    return entry.get("largest_3", entry["all"])


def fitted_n_at_limit(rows, fits: dict, kind: str, limit: float, clock: str) -> float | None:
    """The n at which a path's fitted time reaches ``limit`` (an extrapolation).

    FOM: the fit of its time to convergence (over the 3 largest n when there are more).  A
    ROM path: its set-up's fit (likewise) plus the median of the rest of the path (projection
    + ROM iLQR, nearly independent of n); None when that rest alone exceeds the limit.
    """
    if kind == "fom":
        return _asymptotic(fits["fom_total"]).solve_for(limit) if "fom_total" in fits else None
    if f"{kind}_setup" not in fits:
        return None
    suffix = CLOCKS[clock]
    rest = [r[kind]["path" + suffix] - r[kind]["setup" + suffix] for r in rows
            if value(r, kind, "path" + suffix, True) and value(r, kind, "setup" + suffix)]
    if not rest or statistics.median(rest) >= limit:
        return None
    return _asymptotic(fits[f"{kind}_setup"]).solve_for(limit - statistics.median(rest))


# -- markdown -------------------------------------------------------------------------------
def _stopped(rec: dict) -> str:
    parts = [f"{r['status']} at {cell(r['wall_s'])} s, {cell(r['iterations_done'])} it"
             for r in rec["stopped"]]
    return "; ".join(parts)


def _pair(rec: dict | None, stem: str, complete: bool = False) -> str:
    """"wall / CPU" of a field; for a to-convergence field (``complete``) of a path with runs
    stopped before convergence, a lower bound or the count of runs that converged."""
    if rec is None:
        return "–"
    text = f"{cell(rec.get(stem + '_s'))} / {cell(rec.get(stem + '_cpu_s'))}"
    if not complete or not rec["stopped"]:
        return text
    if not rec["complete"]:
        r = max(rec["stopped"], key=lambda r: r["wall_s"] or 0)
        return (f"> {cell(r['wall_s'])} / {cell(r['cpu_s'])} ({r['status']}, "
                f"{cell(r['iterations_done'])} it)")
    return f"{text} ({rec['complete_runs']} of {rec['runs']} runs; {_stopped(rec)})"


def time_table(rows, x: str) -> list[str]:
    head = [x, "FOM s/it", "FOM it", "FOM to conv. [s]"]
    for kind in ("bt", "lqgbt"):
        head += [f"{LABELS[kind]} set-up [s]", f"{LABELS[kind]} ROM s/it",
                 f"{LABELS[kind]} ROM it", f"{LABELS[kind]} ROM solve [s]",
                 f"{LABELS[kind]} path [s]"]
    head.append("load (1 min)")
    body = []
    for r in rows:
        fom = r.get("fom")
        its = None if fom is None else fom["iterations"] if fom["complete"] else fom[
            "iterations_done"]
        cells = [str(r[x]), _pair(fom, "per_iteration"), cell(its), _pair(fom, "path", True)]
        for kind in ("bt", "lqgbt"):
            rec = r.get(kind)
            cells += [_pair(rec, "setup"), _pair(rec, "per_iteration"),
                      cell(value(r, kind, "iterations")), _pair(rec, "solve", True),
                      _pair(rec, "path", True)]
        cells.append(", ".join(f"{v:.1f}" for v in r["load"]))
        body.append(cells)
    return markdown_table(head, body)


def cost_table(rows, x: str) -> list[str]:
    head = [x, "FOM iLQR cost", "BT ROM cost", "BT: FOM cost of its control", "LQG-BT ROM cost",
            "LQG-BT: FOM cost of its control", "peak RSS FOM / BT / LQG-BT [GB]",
            "FOM evaluation BT / LQG-BT [s]"]
    body = []
    for r in rows:
        fom_cost = format_value(value(r, "fom", "cost"), 5)
        if r.get("fom") is not None and not r["fom"]["complete"] and fom_cost != "–":
            fom_cost += " (not converged)"
        cells = [str(r[x]), fom_cost]
        for kind in ("bt", "lqgbt"):
            cells += [format_value(value(r, kind, key), 5) for key in ("rom_cost", "fom_cost")]
        cells.append(" / ".join(cell(value(r, k, "peak_rss_gb")) for k in KINDS))
        cells.append(" / ".join(cell(value(r, k, "fom_eval_s")) for k in ("bt", "lqgbt")))
        body.append(cells)
    return markdown_table(head, body)


def fit_table(fits: dict, var: str) -> list[str]:
    """fits: {"wall": {...}, "cpu": {...}} of one axis."""
    head = ["series", "p (wall), all points", "p (CPU), all points", "p (CPU), largest 3",
            "p (CPU), last 2", "thesis"]
    body = []
    for name in SERIES:
        if name not in fits["wall"] and name not in fits["cpu"]:
            continue
        cells = [SERIES[name].label]
        for clock, part in (("wall", "all"), ("cpu", "all"), ("cpu", "largest_3")):
            f = fits[clock].get(name, {}).get(part)
            cells.append(f.describe() if f else "–")
        local = fits["cpu"].get(name, {}).get("last_2")
        cells.append(f"{local.exponent:.2f} ({local.x_min:g} to {local.x_max:g})" if local
                     else "–")
        cells.append(CLAIMS.get(var, {}).get(name, ""))
        body.append(cells)
    return markdown_table(head, body)


def break_even_lines(be: dict, clock: str) -> list[str]:
    lines = []
    for kind, e in be.items():
        sp = ", ".join(f"n={n}: {s:.3g}x" for n, s in zip(e["n"], e["speedup"], strict=True))
        lines.append(f"- {LABELS[kind]} ({clock} time): FOM time / (set-up + projection + ROM "
                     f"iLQR) = {sp or '–'}.")
        crossings = e["measured_crossings"]
        lines.append("  Crossing between measured points (log-log interpolation): "
                     + (", ".join(f"n ≈ {c:.0f}" for c in crossings) if crossings else "none")
                     + ".")
        fc = e.get("fit_crossing")
        if fc:
            iv = fc["interval"]
            lines.append(f"  The two power-law fits cross at n ≈ {fc['x']:.3g}"
                         + (f" (68 % interval {iv[0]:.3g} to {iv[1]:.3g})" if iv else "")
                         + ("" if fc["inside"] else
                            ", outside the measured range: an extrapolation") + ".")
    return lines


def largest_lines(big: dict, limit: float) -> list[str]:
    lines = []
    for kind, e in big.items():
        line = (f"- {LABELS[kind]} path: largest measured n at which every run converged within "
                f"{limit:g} s: {cell(e['largest_ok'])}")
        for n, info in sorted(e["not_ok"].items()):
            what = [f"{info['converged_runs']} of {info['runs']} runs converged"]
            if info["converged_total_s"] is not None:
                what.append(f"in {cell(info['converged_total_s'])} s")
            what += [f"{s['status']} at {cell(s['wall_s'])} s after "
                     f"{cell(s['iterations_done'])} "
                     "iterations" for s in info["stopped"]]
            line += f"; n = {n}: {', '.join(what)} (peak {cell(info['peak_rss_gb'])} GB)"
        fitted = [f"{e[k]:.3g} ({k.rsplit('_', 1)[-1]} fit)" for k in
                  ("fitted_n_at_limit_wall", "fitted_n_at_limit_cpu") if k in e]
        if fitted:
            line += (f". The fitted time (FOM: to convergence; ROM paths: set-up fit + the rest)"
                     f" reaches {limit:g} s at n ≈ " + ", ".join(fitted) + " (extrapolated)")
        lines.append(line + ".")
    return lines


def profile_lines(rows) -> list[str]:
    profiled = [(r, r["fom"]["profile"]) for r in rows if r.get("fom") and r["fom"]["profile"]]
    if not profiled:
        return []
    head = ["n", "N", "profiled solve [s]", "linearize", "backward pass", "forward pass",
            "initial rollout", "linalg.solve (all)", "quadratic-term Jacobian (all)",
            "Riccati steps"]
    body = []
    for r, p in profiled:
        ph = p["phases"]
        body.append([str(r["n"]), str(r["N"]), cell(p["total_s"])] + [
            f"{100 * (ph[k]['share'] or 0):.0f} %" for k in (
                "linearize", "backward_pass", "forward_pass", "initial_rollout", "linalg_solve",
                "quadratic_jacobian", "riccati_step")])
    return ["", "### Where a FOM solve's time goes (cProfile, share of the solve)", ""] + \
        markdown_table(head, body)


def report(rows, n_ref: int, N_ref: int, limit: float) -> tuple[str, dict]:
    """The markdown and the numbers behind it."""
    loads = [v for r in rows for v in r["load"]]
    threads = sorted({t for r in rows for t in r["threads"]}, key=str)
    md = ["## Scaling: iLQR on the FOM vs reduce-then-solve", "",
          f"Thesis: {THESIS}.", "",
          f"{len(rows)} points, {sum(r['jobs'] for r in rows)} jobs; threads per process "
          f"{threads}; 1-minute load average at the start of the jobs "
          f"{min(loads, default=0):.1f} to {max(loads, default=0):.1f} on a shared machine. "
          "Cells are \"wall / CPU\" seconds (CPU: the process's own CPU time, what one "
          "thread would take on an idle core), medians over the jobs of a point; s/it is the "
          "median over a solve's iterations. \"> t (timeout, k it)\": stopped at the time "
          "limit after k iterations, a lower bound, never fitted."]
    numbers: dict = {"n_ref": n_ref, "N_ref": N_ref, "limit_s": limit}
    for var, title in (("n", f"mesh n (N = {N_ref}, B = 1)"),
                       ("N", f"horizon N (n = {n_ref}, B = 1)"),
                       ("B", f"batch B (n = {n_ref}, N = {N_ref}; ROM paths)")):
        pts = axis(rows, var, n_ref, N_ref)
        if len({r[var] for r in pts}) < 2:
            continue
        fits = {clock: fits_for(pts, var, SERIES, clock) for clock in CLOCKS}
        mem = fits_for(pts, var, MEMORY)
        numbers[var] = {"fits": {c: {k: {t: asdict(f) for t, f in v.items()}
                                     for k, v in by.items()} for c, by in fits.items()},
                        "memory_fits": {k: asdict(v["all"]) for k, v in mem.items()}}
        md += ["", f"### Against the {title}", ""] + time_table(pts, var) + [""]
        md += cost_table(pts, var) + ["", f"Fitted exponents p, time ∝ {var}^p (± standard "
                                          "error):", ""]
        md += fit_table(fits, var)
        if mem:
            md += ["", "Peak RSS ∝ " + "; ".join(f"{MEMORY[k]}: {var}^{v['all'].describe()}"
                                                 for k, v in mem.items()) + "."]
        if var == "n":
            be = {clock: break_even(pts, fits[clock], clock) for clock in CLOCKS}
            big = largest_n(pts, fits, limit)
            numbers["n"].update(break_even=be, largest_n=big)
            md += ["", "### Break-even: FOM iLQR to convergence vs set-up + ROM iLQR", ""]
            md += break_even_lines(be["wall"], "wall") + break_even_lines(be["cpu"], "CPU")
            md += ["", f"### Largest n within {limit:g} s (model assembly + path, wall time, "
                   "to convergence)", ""] + largest_lines(big, limit)
        md += profile_lines(pts)
    return "\n".join(md) + "\n", numbers


# -- figures --------------------------------------------------------------------------------
STYLE = {"fom_per_iteration": ("C0", "o", "--"), "fom_total": ("C0", "o", "-"),
         "bt_setup": ("C1", "s", "-"), "lqgbt_setup": ("C2", "D", "-"),
         "bt_rom_per_iteration": ("C1", "v", "--"), "bt_rom_total": ("C1", "v", ":"),
         "lqgbt_rom_per_iteration": ("C2", "^", "--"), "lqgbt_rom_total": ("C2", "^", ":"),
         "bt_path": ("C1", "x", "-."), "lqgbt_path": ("C2", "x", "-."),
         "fom": ("C0", "o", "-"), "bt": ("C1", "s", "-"), "lqgbt": ("C2", "D", "-")}
PLOTTED = ("fom_per_iteration", "fom_total", "bt_setup", "lqgbt_setup", "bt_rom_total",
           "lqgbt_rom_total", "bt_path", "lqgbt_path")
FITTED = ("fom_per_iteration", "fom_total", "bt_setup", "lqgbt_setup")


def plot_axis(rows, x: str, title: str, clock: str = "cpu", thesis_slope: float | None = None):
    """Times against x (log-log) on ``clock``, FOM solves stopped at the limit as open
    triangles (lower bounds); peak memory beside."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, mx) = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained",
                                 gridspec_kw={"width_ratios": [2, 1]})
    for name in PLOTTED:
        xs, ts = series(rows, x, name, clock)
        if not xs:
            continue
        color, marker, ls = STYLE[name]
        label = SERIES[name].label
        if len(set(xs)) >= 2 and name in FITTED:
            label += f" (∝ {x}^{power_law_fit(xs, ts).exponent:.2f})"
        ax.plot(xs, ts, marker=marker, ls=ls, color=color, label=label)
    lower = "wall_s" if clock == "wall" else "cpu_s"
    stopped = [(r[x], s[lower]) for r in rows if r.get("fom") for s in r["fom"]["stopped"]
               if s.get(lower)]
    if stopped:
        ax.plot(*zip(*stopped, strict=True), "^", mfc="none", color="C0", ms=10,
                label="FOM iLQR stopped at the limit (lower bound)")
    xs, ts = series(rows, x, "fom_per_iteration", clock)
    if thesis_slope and xs:
        ref = np.array([xs[0], xs[-1]], dtype=float)
        ax.plot(ref, ts[-1] * (ref / xs[-1]) ** thesis_slope, color="gray", lw=1.5,
                ls=(0, (1, 2)), label=f"thesis: ∝ {x}^{thesis_slope:g} (through the last FOM "
                                      "per-iteration point)")
    ax.set(xscale="log", yscale="log", xlabel=x, ylabel=f"{clock} time [s]", title=title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    for kind in MEMORY:
        xs, ms = series(rows, x, kind)
        if xs:
            color, marker, ls = STYLE[kind]
            mx.plot(xs, ms, marker=marker, ls=ls, color=color, label=MEMORY[kind])
    mx.set(xscale="log", yscale="log", xlabel=x, ylabel="peak RSS [GB]", title="memory")
    mx.grid(True, which="both", alpha=0.3)
    mx.legend(fontsize=7)
    return fig


def write(rows, out: Path, n_ref: int, N_ref: int, limit: float, clock: str = "cpu",
          tensorboard: bool = True):
    """scaling.md, scaling_fits.json, the figures (PNG and TensorBoard) into ``out``."""
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {sorted(CLOCKS)}, got {clock!r}")
    out.mkdir(parents=True, exist_ok=True)
    md, numbers = report(rows, n_ref, N_ref, limit)
    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "tb"))
    import matplotlib.pyplot as plt

    figures = {}
    for var, name, title, slope in (
            ("n", "scaling_n", f"time against n (N = {N_ref})", 2.4),
            ("N", "scaling_N", f"time against N (n = {n_ref})", 1.0),
            ("B", "scaling_batch", f"time against B (n = {n_ref}, N = {N_ref})", None)):
        pts = axis(rows, var, n_ref, N_ref)
        if len({r[var] for r in pts}) < 2:
            continue
        fig = plot_axis(pts, var, f"{title}, {clock} time", clock, slope)
        fig.savefig(out / f"{name}.png", dpi=120)
        figures[name] = str(out / f"{name}.png")
        if writer is not None:
            writer.add_figure(f"figures/{name}", fig, close=False)
            for s in (*SERIES, *MEMORY):
                for c in CLOCKS if s in SERIES else ("",):
                    tag = f"{name}/{s}" + ("" if c in ("", "wall") else f"_{c}")
                    for xv, tv in zip(*series(pts, var, s, c or "wall"), strict=True):
                        writer.add_scalar(tag, tv, int(xv))
        plt.close(fig)
    if writer is not None:
        writer.close()
    (out / "scaling.md").write_text(md)
    numbers["figures"] = figures
    (out / "scaling_fits.json").write_text(json.dumps(numbers, indent=1, default=_json))
    return md, numbers


def _json(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, tuple):
        return list(v)
    raise TypeError(f"not JSON serializable: {type(v).__name__}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--n-ref", type=int, default=101)
    parser.add_argument("--N-ref", type=int, default=500)
    parser.add_argument("--limit", type=float, default=600.0,
                        help="time budget of a path for the 'largest n' verdict [s]")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu",
                        help="the time the figures show (tables and fits give both)")
    parser.add_argument("--no-tensorboard", action="store_true")
    args = parser.parse_args(argv)
    rows = read_points(args.dirs)
    if not rows:
        print(f"no scaling results.json under {[str(d) for d in args.dirs]}", file=sys.stderr)
        return 1
    md, _ = write(rows, args.out or args.dirs[0], args.n_ref, args.N_ref, args.limit,
                  args.clock, not args.no_tensorboard)
    print(md)
    return 0
