"""Issue 7's report: tables, power-law fits, break-even and largest n across scaling sweeps.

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
import math
import statistics
import sys
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

KINDS = ("fom", "bt", "lqgbt")
LABELS = {"fom": "FOM", "bt": "BT", "lqgbt": "LQG-BT"}
THESIS = ("Sec. 2.2.1: O(N (n^2.4 + m^2.4)) per iteration (\"state of the art\" matrix "
          "multiplication and inversion); Sec. 1.2.1: per-iteration time \"increases "
          "quadratically\" with the dimension")
NUMERIC = ("per_iteration_s", "path_s", "solve_s", "setup_s", "project_s", "initial_s",
           "build_s", "fom_eval_s", "peak_rss_gb", "baseline_rss_gb", "fom_cost", "cost",
           "rom_cost", "iterations", "iterations_done", "iterations_max", "wall_s")


# -- fits -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PowerFit:
    """t = prefactor · x^exponent fitted to ``points`` (x, t) pairs in log-log space.

    ``exponent_se`` is the slope's standard error (None with 2 points), ``r2`` the coefficient
    of determination of log t, ``cov`` the (2, 2) covariance of (log prefactor, exponent).
    """

    exponent: float
    exponent_se: float | None
    prefactor: float
    r2: float
    points: int
    x_min: float
    x_max: float
    cov: tuple[tuple[float, float], tuple[float, float]] | None = None

    def __call__(self, x):
        return self.prefactor * np.asarray(x, dtype=float) ** self.exponent

    def solve_for(self, t: float) -> float:
        """The x at which the fitted time is t."""
        return (t / self.prefactor) ** (1.0 / self.exponent)

    def describe(self) -> str:
        se = "" if self.exponent_se is None else f" ± {self.exponent_se:.2f}"
        return (f"{self.exponent:.2f}{se} (R² = {self.r2:.3f}, {self.points} points, "
                f"x = {self.x_min:g} to {self.x_max:g})")


def power_law_fit(x, t) -> PowerFit:
    """Least squares fit of log t = log c + p log x.  x, t: (k,) positive, k >= 2 distinct x."""
    x, t = np.asarray(x, dtype=float), np.asarray(t, dtype=float)
    if x.shape != t.shape or x.ndim != 1:
        raise ValueError(f"x and t must be 1-D of one length, got {x.shape} and {t.shape}")
    if not (np.all(x > 0) and np.all(t > 0) and np.all(np.isfinite(x * t))):
        raise ValueError("power_law_fit needs finite positive x and t")
    if np.unique(x).size < 2:
        raise ValueError(f"power_law_fit needs at least 2 distinct x, got {x.tolist()}")
    lx, lt = np.log(x), np.log(t)
    X = np.stack([np.ones_like(lx), lx], axis=1)
    coef, *_ = np.linalg.lstsq(X, lt, rcond=None)
    resid = lt - X @ coef
    ss_res, ss_tot = float(resid @ resid), float(((lt - lt.mean()) ** 2).sum())
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0
    k = x.size
    cov = se = None
    if k > 2:
        c = ss_res / (k - 2) * np.linalg.inv(X.T @ X)
        cov = ((float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1])))
        se = math.sqrt(c[1, 1])
    return PowerFit(float(coef[1]), se, float(math.exp(coef[0])), r2, k, float(x.min()),
                    float(x.max()), cov)


def crossing(a: PowerFit, b: PowerFit, draws: int = 4000, seed: int = 0) -> dict | None:
    """Where the fits meet (a(x) = b(x)), with a 68 % interval from their covariances.

    Returns None for parallel fits; ``interval`` is None unless both fits have 3+ points.
    ``inside`` says whether x lies within both fits' x ranges (otherwise it is extrapolated).
    """
    dp = a.exponent - b.exponent
    if abs(dp) < 1e-12:
        return None
    x = math.exp((math.log(b.prefactor) - math.log(a.prefactor)) / dp)
    out = {"x": x, "interval": None,
           "inside": max(a.x_min, b.x_min) <= x <= min(a.x_max, b.x_max)}
    if a.cov is not None and b.cov is not None:
        rng = np.random.default_rng(seed)
        pa = rng.multivariate_normal([math.log(a.prefactor), a.exponent], a.cov, draws)
        pb = rng.multivariate_normal([math.log(b.prefactor), b.exponent], b.cov, draws)
        lx = (pb[:, 0] - pa[:, 0]) / (pa[:, 1] - pb[:, 1])
        lo, mid, hi = np.percentile(lx, [16, 50, 84])
        out["interval"] = (math.exp(lo), math.exp(hi))
        out["median"] = math.exp(mid)
    return out


def bracketed_crossings(x, ta, tb) -> list[float]:
    """x where ta - tb changes sign between neighbouring points, log-log interpolated.

    x (k,) increasing, ta, tb (k,) positive times measured at x.
    """
    out = []
    d = [math.log(p) - math.log(q) for p, q in zip(ta, tb, strict=True)]
    for i in range(len(d) - 1):
        if d[i] == 0:
            out.append(float(x[i]))
        elif d[i] * d[i + 1] < 0:
            w = d[i] / (d[i] - d[i + 1])
            out.append(float(math.exp((1 - w) * math.log(x[i]) + w * math.log(x[i + 1]))))
    if d and d[-1] == 0:
        out.append(float(x[-1]))
    return out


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


def aggregate(recs: list[dict]) -> dict:
    """Medians of the numeric fields over the timing (non-profiled) records; the statuses;
    the profile of a profiled one."""
    timing = [r for r in recs if not r.get("profiled")]
    out = {"runs": len(timing), "status": sorted({r["status"] for r in timing}),
           "complete": bool(timing) and all(r.get("complete") for r in timing),
           "profile": next((r["profile"] for r in recs if r.get("profile")), None)}
    for key in NUMERIC:
        vals = [float(r[key]) for r in timing if isinstance(r.get(key), (int, float))
                and not isinstance(r.get(key), bool)]
        out[key] = statistics.median(vals) if vals else None
    out["stopped_at_s"] = max((r.get("wall_s") or 0 for r in timing), default=None)
    return out


def axis(rows, name: str, n_ref: int, N_ref: int) -> list[dict]:
    keep = {"n": lambda r: r["N"] == N_ref and r["B"] == 1,
            "N": lambda r: r["n"] == n_ref and r["B"] == 1,
            "B": lambda r: r["n"] == n_ref and r["N"] == N_ref}[name]
    return sorted((r for r in rows if keep(r)), key=lambda r: r[name])


# -- series ---------------------------------------------------------------------------------
def value(row, kind: str, key: str, complete: bool = False):
    rec = row.get(kind)
    if rec is None or rec.get(key) is None:
        return None
    if complete and not rec["complete"]:
        return None
    return rec[key]


SERIES = {  # name: (kind, field, needs convergence, label)
    "fom_per_iteration": ("fom", "per_iteration_s", False, "FOM iLQR, per iteration"),
    "fom_total": ("fom", "path_s", True, "FOM iLQR, to convergence"),
    "bt_setup": ("bt", "setup_s", False, "BT set-up (Gramians + SVD)"),
    "lqgbt_setup": ("lqgbt", "setup_s", False, "LQG-BT set-up (Riccati + SVD)"),
    "bt_rom_per_iteration": ("bt", "per_iteration_s", False, "ROM iLQR (BT), per iteration"),
    "bt_rom_total": ("bt", "solve_s", True, "ROM iLQR (BT), to convergence"),
    "lqgbt_rom_per_iteration": ("lqgbt", "per_iteration_s", False,
                                "ROM iLQR (LQG-BT), per iteration"),
    "lqgbt_rom_total": ("lqgbt", "solve_s", True, "ROM iLQR (LQG-BT), to convergence"),
    "bt_path": ("bt", "path_s", True, "BT path: set-up + projection + ROM iLQR"),
    "lqgbt_path": ("lqgbt", "path_s", True, "LQG-BT path: set-up + projection + ROM iLQR"),
    "fom_peak_rss": ("fom", "peak_rss_gb", False, "FOM path peak RSS"),
    "bt_peak_rss": ("bt", "peak_rss_gb", False, "BT path peak RSS"),
    "lqgbt_peak_rss": ("lqgbt", "peak_rss_gb", False, "LQG-BT path peak RSS"),
}


def series(rows, x: str, name: str) -> tuple[list[float], list[float]]:
    kind, key, complete, _ = SERIES[name]
    pts = [(r[x], value(r, kind, key, complete)) for r in rows]
    pts = [(a, b) for a, b in pts if b is not None and b > 0]
    return [a for a, _ in pts], [b for _, b in pts]


def fits_for(rows, x: str, names, tail: int = 3) -> dict:
    """Fits of each series over all its points, and over its ``tail`` largest x."""
    out = {}
    for name in names:
        xs, ts = series(rows, x, name)
        if len(set(xs)) < 2:
            continue
        entry = {"all": power_law_fit(xs, ts)}
        if len(xs) > tail:
            entry[f"largest_{tail}"] = power_law_fit(xs[-tail:], ts[-tail:])
        out[name] = entry
    return out


# -- the analyses ---------------------------------------------------------------------------
def break_even(rows, fits: dict) -> dict:
    """FOM iLQR to convergence against each reduce-then-solve path, including its set-up."""
    out = {}
    for kind in ("bt", "lqgbt"):
        both = [r for r in rows if value(r, "fom", "path_s", True) and value(r, kind, "path_s",
                                                                              True)]
        ns = [r["n"] for r in both]
        tf = [r["fom"]["path_s"] for r in both]
        tr = [r[kind]["path_s"] for r in both]
        entry = {"n": ns, "fom_s": tf, "rom_path_s": tr,
                 "speedup": [a / b for a, b in zip(tf, tr, strict=True)],
                 "measured_crossings": bracketed_crossings(ns, tf, tr) if ns else []}
        if "fom_total" in fits and f"{kind}_path" in fits:
            entry["fit_crossing"] = crossing(fits["fom_total"]["all"], fits[f"{kind}_path"]["all"])
        out[kind] = entry
    return out


def largest_n(rows, fits: dict, limit: float) -> dict:
    """Per path: the largest measured n that ran to convergence within ``limit`` seconds
    (model assembly included), the smallest that did not, and the fitted n at the limit."""
    out = {}
    for kind, fit_name in (("fom", "fom_total"), ("bt", "bt_path"), ("lqgbt", "lqgbt_path")):
        ok, not_ok = [], []
        for r in rows:
            rec = r.get(kind)
            if rec is None or rec["runs"] == 0:
                continue
            total = (rec.get("build_s") or 0) + (rec.get("path_s") or 0)
            (ok if rec["complete"] and total <= limit else not_ok).append((r["n"], total, rec))
        entry = {"largest_ok": max(ok, key=lambda e: e[0])[0] if ok else None,
                 "smallest_not_ok": min((e[0] for e in not_ok if not ok or e[0] > max(
                     o[0] for o in ok)), default=None),
                 "not_ok": {e[0]: {"status": e[2]["status"], "iterations_done": e[2].get(
                     "iterations_done") or e[2].get("iterations"), "wall_s": e[2].get("wall_s"),
                                   "peak_rss_gb": e[2].get("peak_rss_gb")} for e in not_ok}}
        if fit_name in fits:
            entry["fitted_n_at_limit"] = fits[fit_name]["all"].solve_for(limit)
        out[kind] = entry
    return out


# -- markdown -------------------------------------------------------------------------------
def fmt(v, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.{digits}g}"
    return str(v)


def _total_cell(rec: dict | None, key: str = "path_s") -> str:
    """A to-convergence time, or the lower bound of one that was stopped."""
    if rec is None:
        return "–"
    if rec["complete"]:
        return fmt(rec.get(key))
    done = rec.get("iterations_done") or rec.get("iterations")
    status = "/".join(rec["status"])
    return f"> {fmt(rec.get('stopped_at_s'))} ({status}, {fmt(done)} it)"


def time_table(rows, x: str) -> list[str]:
    head = (f"| {x} | FOM s/it | FOM it | FOM to conv. [s] | BT set-up [s] | BT ROM s/it | "
            "BT ROM it | BT ROM solve [s] | BT path [s] | LQG-BT set-up [s] | LQG-BT ROM s/it | "
            "LQG-BT ROM it | LQG-BT ROM solve [s] | LQG-BT path [s] | load (1 min) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        f, cells = r.get("fom"), [str(r[x])]
        cells += [fmt(value(r, "fom", "per_iteration_s")),
                  fmt(value(r, "fom", "iterations_done") if f and not f["complete"]
                      else value(r, "fom", "iterations")), _total_cell(f)]
        for kind in ("bt", "lqgbt"):
            rec = r.get(kind)
            cells += [fmt(value(r, kind, "setup_s")), fmt(value(r, kind, "per_iteration_s")),
                      fmt(value(r, kind, "iterations")), _total_cell(rec, "solve_s"),
                      _total_cell(rec)]
        cells.append(", ".join(f"{v:.1f}" for v in r["load"]))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def cost_table(rows, x: str) -> list[str]:
    head = (f"| {x} | FOM iLQR cost | BT ROM cost | BT: FOM cost of its control | LQG-BT ROM cost "
            "| LQG-BT: FOM cost of its control | peak RSS FOM / BT / LQG-BT [GB] | "
            "FOM eval. [s] BT / LQG-BT |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        fom = r.get("fom")
        fom_cost = fmt(value(r, "fom", "cost"), 5)
        if fom is not None and not fom["complete"] and fom_cost != "–":
            fom_cost += " (not converged)"
        cells = [str(r[x]), fom_cost]
        for kind in ("bt", "lqgbt"):
            cells += [fmt(value(r, kind, "rom_cost"), 5), fmt(value(r, kind, "fom_cost"), 5)]
        cells.append(" / ".join(fmt(value(r, k, "peak_rss_gb")) for k in KINDS))
        cells.append(" / ".join(fmt(value(r, k, "fom_eval_s")) for k in ("bt", "lqgbt")))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def fit_table(fits: dict, var: str, claim: str) -> list[str]:
    lines = [f"| series | exponent of {var}, all points | largest 3 points | thesis |",
             "|---|---|---|---|"]
    for name, entry in fits.items():
        tail = entry.get("largest_3")
        thesis = claim if "per_iteration" in name else ""
        lines.append(f"| {SERIES[name][3]} | {entry['all'].describe()} | "
                     f"{tail.describe() if tail else '–'} | {thesis} |")
    return lines


def profile_lines(rows) -> list[str]:
    profiled = [(r, r["fom"]["profile"]) for r in rows if r.get("fom") and r["fom"]["profile"]]
    if not profiled:
        return []
    lines = ["", "### Where a FOM iteration goes (cProfile, cumulative time)", "",
             "| n | N | profiled solve [s] | linearize | backward pass | forward pass | initial "
             "rollout | of which linalg.solve | of which the quadratic term's Jacobian |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r, p in profiled:
        ph = p["phases"]

        def share(k, ph=ph):
            return f"{100 * (ph[k]['share'] or 0):.0f} %"

        lines.append(f"| {r['n']} | {r['N']} | {fmt(p['total_s'])} | {share('linearize')} | "
                     f"{share('backward_pass')} | {share('forward_pass')} | "
                     f"{share('initial_rollout')} | {share('linalg_solve')} | "
                     f"{share('quadratic_jacobian')} |")
    return lines


def report(rows, n_ref: int, N_ref: int, limit: float) -> tuple[str, dict]:
    """The markdown and the numbers behind it."""
    loads = [v for r in rows for v in r["load"]]
    threads = sorted({t for r in rows for t in r["threads"]}, key=str)
    md = ["## Scaling: iLQR on the FOM vs reduce-then-solve (issue 7)", "",
          f"Thesis: {THESIS}.", "",
          f"{len(rows)} points, {sum(r['jobs'] for r in rows)} jobs; threads per process "
          f"{threads}; 1-minute load average at the start of the jobs "
          f"{min(loads, default=0):.1f} to {max(loads, default=0):.1f} (shared 2-core machine: "
          "timings are noisy). Times are medians over the jobs of a point; a per-iteration time "
          "is the median over the iterations of a solve. \"> t (timeout, k it)\": stopped at the "
          "time limit after k iterations, a lower bound, not fitted."]
    numbers: dict = {"n_ref": n_ref, "N_ref": N_ref, "limit_s": limit}
    for var, title, claim in (("n", f"mesh n (N = {N_ref}, B = 1)", "n^2.4"),
                              ("N", f"horizon N (n = {n_ref}, B = 1, T = N dt fixed as run)",
                               "N^1"),
                              ("B", f"batch B (n = {n_ref}, N = {N_ref}; ROM paths)", "–")):
        pts = axis(rows, var, n_ref, N_ref)
        if len({r[var] for r in pts}) < 2:
            continue
        names = [k for k in SERIES if "peak" not in k or var == "n"]
        fits = fits_for(pts, var, names)
        numbers[var] = {"fits": {k: {t: asdict(f) for t, f in v.items()} for k, v in fits.items()}}
        md += ["", f"### Against the {title}", ""] + time_table(pts, var) + [""]
        md += cost_table(pts, var) + ["", f"Fitted exponents (time ∝ {var}^p):", ""]
        md += fit_table(fits, var, claim)
        if var == "n":
            be = break_even(pts, fits)
            big = largest_n(pts, fits, limit)
            numbers["n"]["break_even"] = be
            numbers["n"]["largest_n"] = big
            md += ["", "### Break-even: FOM iLQR to convergence vs set-up + ROM iLQR", ""]
            for kind, e in be.items():
                sp = ", ".join(f"n={n}: {s:.3g}x" for n, s in zip(e["n"], e["speedup"],
                                                                 strict=True))
                md.append(f"- {LABELS[kind]}: speed-up of reduce-then-solve (FOM time / path "
                          f"time) {sp or '–'}.")
                if e["measured_crossings"]:
                    md.append(f"  Measured crossing (log-log interpolation between points): "
                              f"n ≈ {', '.join(f'{c:.0f}' for c in e['measured_crossings'])}.")
                else:
                    md.append("  No crossing between measured points.")
                fc = e.get("fit_crossing")
                if fc:
                    iv = fc["interval"]
                    md.append(f"  The fits cross at n ≈ {fc['x']:.3g}"
                              + (f" (68 % interval {iv[0]:.3g} to {iv[1]:.3g})" if iv else "")
                              + ("" if fc["inside"] else ", outside the measured range: an "
                                 "extrapolation"))
            md += ["", f"### Largest n within {limit:g} s (model assembly + path, to "
                   "convergence)", ""]
            for kind, e in big.items():
                line = (f"- {LABELS[kind]} path: largest measured n that made it: "
                        f"{fmt(e['largest_ok'])}; smallest that did not: "
                        f"{fmt(e['smallest_not_ok'])}")
                for n, info in sorted(e["not_ok"].items()):
                    line += (f"; n={n}: {'/'.join(info['status'])} after "
                             f"{fmt(info['wall_s'])} s, {fmt(info['iterations_done'])} it, "
                             f"peak {fmt(info['peak_rss_gb'])} GB")
                if "fitted_n_at_limit" in e:
                    line += (f". The fit reaches {limit:g} s at n ≈ {e['fitted_n_at_limit']:.3g} "
                             "(extrapolated)")
                md.append(line + ".")
        md += profile_lines(pts)
    return "\n".join(md) + "\n", numbers


# -- figures --------------------------------------------------------------------------------
STYLE = {"fom_per_iteration": ("C0", "o", "--"), "fom_total": ("C0", "o", "-"),
         "bt_setup": ("C1", "s", "-"), "lqgbt_setup": ("C2", "D", "-"),
         "bt_rom_per_iteration": ("C1", "v", "--"), "bt_rom_total": ("C1", "v", ":"),
         "lqgbt_rom_per_iteration": ("C2", "^", "--"), "lqgbt_rom_total": ("C2", "^", ":"),
         "bt_path": ("C1", "x", "-."), "lqgbt_path": ("C2", "x", "-."),
         "fom_peak_rss": ("C0", "o", "-"), "bt_peak_rss": ("C1", "s", "-"),
         "lqgbt_peak_rss": ("C2", "D", "-")}


def plot_axis(rows, x: str, title: str, thesis_slope: float | None = None):
    """Times against x (log-log), with FOM lower bounds as open triangles; memory beside."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, mx) = plt.subplots(1, 2, figsize=(12, 4.5), layout="constrained",
                                 gridspec_kw={"width_ratios": [2, 1]})
    for name in ("fom_per_iteration", "fom_total", "bt_setup", "lqgbt_setup", "bt_rom_total",
                 "lqgbt_rom_total", "bt_path", "lqgbt_path"):
        xs, ts = series(rows, x, name)
        if not xs:
            continue
        color, marker, ls = STYLE[name]
        label = SERIES[name][3]
        if len(set(xs)) >= 2 and name in ("fom_per_iteration", "fom_total", "bt_setup",
                                          "lqgbt_setup"):
            f = power_law_fit(xs, ts)
            label += f" (∝ {x}^{f.exponent:.2f})"
        ax.plot(xs, ts, marker=marker, ls=ls, color=color, label=label)
    stopped = [(r[x], r["fom"]["stopped_at_s"]) for r in rows
               if r.get("fom") and not r["fom"]["complete"] and r["fom"]["stopped_at_s"]]
    if stopped:
        ax.plot(*zip(*stopped, strict=True), "^", mfc="none", color="C0", ms=9,
                label="FOM iLQR stopped at the limit (lower bound)")
    xs, ts = series(rows, x, "fom_per_iteration")
    if thesis_slope and xs:
        ref = np.array([xs[0], xs[-1]], dtype=float)
        ax.plot(ref, ts[-1] * (ref / xs[-1]) ** thesis_slope, color="gray", lw=1, ls=(0, (1, 3)),
                label=f"thesis: ∝ {x}^{thesis_slope} (through the last FOM point)")
    ax.set(xscale="log", yscale="log", xlabel=x, ylabel="wall time [s]", title=title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    for name in ("fom_peak_rss", "bt_peak_rss", "lqgbt_peak_rss"):
        xs, ms = series(rows, x, name)
        if xs:
            color, marker, ls = STYLE[name]
            mx.plot(xs, ms, marker=marker, ls=ls, color=color, label=SERIES[name][3])
    mx.set(xscale="log", yscale="log", xlabel=x, ylabel="peak RSS [GB]", title="memory")
    mx.grid(True, which="both", alpha=0.3)
    mx.legend(fontsize=7)
    return fig


def write(rows, out: Path, n_ref: int, N_ref: int, limit: float, tensorboard: bool = True):
    out.mkdir(parents=True, exist_ok=True)
    md, numbers = report(rows, n_ref, N_ref, limit)
    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "tb"))
    figures = {}
    import matplotlib.pyplot as plt

    for var, name, title, slope in (
            ("n", "scaling_n", f"time against n (N = {N_ref})", 2.4),
            ("N", "scaling_N", f"time against N (n = {n_ref})", 1.0),
            ("B", "scaling_batch", f"time against B (n = {n_ref}, N = {N_ref})", None)):
        pts = axis(rows, var, n_ref, N_ref)
        if len({r[var] for r in pts}) < 2:
            continue
        fig = plot_axis(pts, var, title, slope)
        fig.savefig(out / f"{name}.png", dpi=120)
        figures[name] = str(out / f"{name}.png")
        if writer is not None:
            writer.add_figure(f"figures/{name}", fig, close=False)
            for s in SERIES:
                for xv, tv in zip(*series(pts, var, s), strict=True):
                    writer.add_scalar(f"{name}/{s}", tv, int(xv))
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
    parser.add_argument("--no-tensorboard", action="store_true")
    args = parser.parse_args(argv)
    rows = read_points(args.dirs)
    if not rows:
        print(f"no scaling results.json under {[str(d) for d in args.dirs]}", file=sys.stderr)
        return 1
    md, _ = write(rows, args.out or args.dirs[0], args.n_ref, args.N_ref, args.limit,
                  not args.no_tensorboard)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
