"""The large-scale report: the n sweep of ``large_scale`` jobs as tables, power-law fits of every
phase's time, figures and the mesh-convergence verdict.

python experiments/large_scale_report.py results/large_scale [DIR ...] [--out DIR]
    [--clock cpu|wall] [--fit-min-n 1000] [--tol 0.01]

Reads every results.json under the DIRs that a large_scale job wrote (keys ``n`` and
``phases``; one job per n, the newest when an n occurs twice) and writes to ``--out`` (default:
the first DIR): ``large_scale.md`` (tables and verdicts), ``large_scale.json`` (the same
numbers), ``fig_large_scale_times.png`` (time of every phase against n, log-log, with fitted
exponents) and ``fig_large_scale_costs.png`` (FOM cost of the BT / LQG-BT controllers, open loop
and feedback, against n).  Every number comes from the jobs' results.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from torch_ilqr.experiment.builders import METHOD_NAMES, ROM_METHODS
from torch_ilqr.experiment.outputs import to_jsonable
from torch_ilqr.experiment.scaling.fitting import PowerFit, power_law_fit
from torch_ilqr.experiment.tables import cost_cell, format_value, markdown_table

DEPLOYMENTS = {"open_loop": "open loop", "feedback": "ROM-gain feedback"}
CLOCKS = {"cpu": "cpu_s", "wall": "wall_s"}
STAGES = ("balance", "reduce", "rom_ilqr", "open_loop", "feedback")
COMMON = ("build", "uncontrolled")


def cell(v) -> str:
    """A cell of this report: 3 significant digits."""
    return format_value(v, 3)


def number(v) -> float | None:
    """A results.json number (non-finite ones are stored as "inf" / "nan") as a float."""
    if v is None or isinstance(v, bool):
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


# -- reading ---------------------------------------------------------------------------------
def read_jobs(dirs) -> list[dict]:
    """The large_scale results under ``dirs``, one per n (the newest file wins), by n."""
    found: dict[int, tuple[float, dict]] = {}
    for d in dirs:
        for path in Path(d).rglob("results.json"):
            res = json.loads(path.read_text())
            if "phases" not in res or "n" not in res:
                continue
            stamp = path.stat().st_mtime
            if res["n"] not in found or found[res["n"]][0] < stamp:
                found[res["n"]] = (stamp, dict(res, job_dir=str(path.parent)))
    return [found[n][1] for n in sorted(found)]


def methods_in(jobs: list[dict]) -> list[str]:
    return [m for m in ROM_METHODS if any(m in job for job in jobs)]


def phase_names(jobs: list[dict]) -> list[str]:
    """Every phase that some job measured, in the order of the study."""
    order = list(COMMON) + [f"{m}/{s}" for m in ROM_METHODS for s in STAGES] + ["fom_ilqr"]
    seen = {name for job in jobs for name in job["phases"]}
    return [name for name in order if name in seen] + sorted(seen - set(order))


# -- analysis --------------------------------------------------------------------------------
def phase_fit(jobs: list[dict], name: str, clock: str, min_n: int = 0) -> PowerFit | None:
    """time = c n^p of one phase over the jobs with n >= min_n (None below 2 distinct n)."""
    pts = [(job["n"], job["phases"][name][CLOCKS[clock]]) for job in jobs
           if name in job["phases"] and job["n"] >= min_n]
    pts = [(n, t) for n, t in pts if t > 0]
    if len({n for n, _ in pts}) < 2:
        return None
    return power_law_fit([n for n, _ in pts], [t for _, t in pts])


def fits(jobs: list[dict], clock: str, min_n: int) -> dict[str, dict]:
    """Per phase: the fit over all n and over n >= min_n ("tail"), as dicts (or None)."""
    out = {}
    for name in phase_names(jobs):
        pair = {"all": phase_fit(jobs, name, clock), "tail": phase_fit(jobs, name, clock, min_n)}
        out[name] = {k: None if f is None else {"exponent": f.exponent, "se": f.exponent_se,
                                                "prefactor": f.prefactor, "r2": f.r2,
                                                "points": f.points, "n_min": f.x_min,
                                                "n_max": f.x_max}
                     for k, f in pair.items()}
    return out


def cost_series(jobs: list[dict], method: str, deployment: str) -> list[tuple[int, float]]:
    """(n, FOM cost) of one controller over the jobs that ran it."""
    key = f"fom_cost_{deployment}"
    return [(job["n"], number(job[method][key])) for job in jobs
            if number(job.get(method, {}).get(key)) is not None]


def relative_changes(series: list[tuple[int, float]]) -> list[dict]:
    """|J(n_i) − J(n_{i−1})| / |J(n_i)| between successive meshes."""
    return [{"from": a, "to": b, "change": abs(jb - ja) / abs(jb) if jb else math.inf}
            for (a, ja), (b, jb) in zip(series, series[1:], strict=False)]


def converges(changes: list[dict], tol: float) -> bool | None:
    """The verdict: the relative change between the two finest meshes is below tol (None with
    fewer than two meshes)."""
    if not changes:
        return None
    return changes[-1]["change"] < tol


def observed_order(changes: list[dict]) -> float | None:
    """p of the fit change ∝ n^(−p) over the successive changes up to the smallest one (the
    discretization regime; later ones sit on a floor of solver tolerances and rounding): the
    rate at which the FOM cost converges in n (2 for an O(h²) error, h = 1/n).  None below 2
    positive changes in that range."""
    pts = [(c["to"], c["change"]) for c in changes if 0 < c["change"] < math.inf]
    if not pts:
        return None
    pts = pts[:min(range(len(pts)), key=lambda i: pts[i][1]) + 1]
    if len(pts) < 2:
        return None
    return -power_law_fit([n for n, _ in pts], [c for _, c in pts]).exponent


def floor(changes: list[dict]) -> float | None:
    """The largest change after the smallest one (None when the changes only decrease): where
    the costs stop converging with n."""
    values = [c["change"] for c in changes]
    if not values:
        return None
    after = values[values.index(min(values)) + 1:]
    return max(after) if after else None


def convergence(jobs: list[dict], methods: list[str], tol: float) -> dict:
    """Per controller (and the uncontrolled FOM): successive relative changes and verdict."""
    out = {"uncontrolled": {"series": [(job["n"], number(job["uncontrolled_cost"]))
                                       for job in jobs if "uncontrolled_cost" in job]}}
    for m in methods:
        for d in DEPLOYMENTS:
            series = cost_series(jobs, m, d)
            if series:
                out[f"{m}/{d}"] = {"series": series}
    for entry in out.values():
        entry["changes"] = relative_changes(entry["series"])
        entry["converges"] = converges(entry["changes"], tol)
        entry["observed_order"] = observed_order(entry["changes"])
        entry["floor"] = floor(entry["changes"])
    return out


def comparison(jobs: list[dict], methods: list[str], finest: int = 2) -> dict:
    """BT against LQG-BT per deployment on the ``finest`` largest meshes: the lower FOM cost
    at each, the gap LQG-BT / BT − 1, and whether the same method wins on all of them."""
    if not set(ROM_METHODS) <= set(methods):
        return {}
    out = {}
    for d in DEPLOYMENTS:
        both = [job for job in jobs if all(number(job.get(m, {}).get(f"fom_cost_{d}"))
                                           is not None for m in ROM_METHODS)]
        rows = []
        for job in both[-finest:]:
            bt, lq = (number(job[m][f"fom_cost_{d}"]) for m in ROM_METHODS)
            rows.append({"n": job["n"], "bt": bt, "lqgbt": lq, "gap": lq / bt - 1.0,
                         "lower": "bt" if bt < lq else "lqgbt" if lq < bt else "tie"})
        if rows:
            out[d] = {"meshes": rows, "holds": len({r["lower"] for r in rows}) == 1}
    return out


# -- tables ----------------------------------------------------------------------------------
def phase_tables(jobs: list[dict], names: list[str]) -> list[str]:
    """Wall (CPU) seconds and peak RSS of every phase per n."""
    head = ["n"] + names
    times = [[str(job["n"])] + [
        f"{cell(p['wall_s'])} ({cell(p['cpu_s'])})" if (p := job["phases"].get(name)) else "–"
        for name in names] for job in jobs]
    memory = [[str(job["n"])] + [
        cell(p["peak_rss_gb"]) if (p := job["phases"].get(name)) else "–" for name in names]
        + [cell(job.get("process_peak_rss_gb"))] for job in jobs]
    return (["### Time per phase: wall s (CPU s)", ""] + markdown_table(head, times)
            + ["", "### Peak resident memory per phase, GB (last column: the process peak)", ""]
            + markdown_table(head + ["process"], memory))


def _leading(values, count: int = 3) -> str:
    finite = [v for v in (number(x) for x in values) if v is not None and math.isfinite(v)]
    return ", ".join(f"{v:.4g}" for v in finite[:count])


def reduction_table(jobs: list[dict], methods: list[str]) -> list[str]:
    """Per n and method: the solver, factor ranks, iterations, residuals, values, bound."""
    head = ["n", "method", "solver", "ranks", "iterations", "final residuals", "exact modes",
            "leading finite values", "error bound (r)"]
    body = []
    for job in jobs:
        for m in methods:
            if m not in job:
                continue
            e = job[m]
            body.append([str(job["n"]), METHOD_NAMES[m], e["solver"],
                         "/".join(str(k) for k in e["ranks"]),
                         "/".join(str(k) for k in e["iterations"]) or "–",
                         ", ".join(f"{number(v):.1e}" for v in e["residuals"]) or "–",
                         str(e["num_exact"]), _leading(e["singular_values"]),
                         f"{cell(number(e['error_bound']))} ({e['order']})"])
    return markdown_table(head, body)


def cost_table(jobs: list[dict], methods: list[str]) -> list[str]:
    """Per n: the uncontrolled FOM cost, each method's ROM cost (iterations) and FOM costs of
    its control in open loop and feedback, and the FOM iLQR reference where run."""
    head = ["n", "uncontrolled"]
    for m in methods:
        head += [f"{METHOD_NAMES[m]} ROM cost (it)"] + [
            f"{METHOD_NAMES[m]} FOM, {label}" for label in DEPLOYMENTS.values()]
    head.append("FOM iLQR (it)")
    body = []
    for job in jobs:
        row = [str(job["n"]), cost_cell(number(job.get("uncontrolled_cost")))]
        for m in methods:
            e = job.get(m, {})
            row.append(f"{cost_cell(number(e.get('rom_cost')))} ({e.get('rom_iterations', '–')})")
            row += [cost_cell(number(e.get(f"fom_cost_{d}"))) for d in DEPLOYMENTS]
        ref = job.get("fom_ilqr")
        row.append(f"{cost_cell(number(ref['cost']))} ({ref['iterations']})" if ref else "–")
        body.append(row)
    return markdown_table(head, body)


def fit_table(fitted: dict, clock: str, min_n: int) -> list[str]:
    def describe(f):
        if f is None:
            return "–"
        se = "" if f["se"] is None else f" ± {f['se']:.2f}"
        return f"{f['exponent']:.2f}{se} (R² {f['r2']:.3f}, {f['points']} pts)"

    body = [[name, describe(f["all"]), describe(f["tail"])] for name, f in fitted.items()]
    return markdown_table([f"phase ({clock} time = c nᵖ)", "p, all n", f"p, n ≥ {min_n}"], body)


def convergence_lines(conv: dict, tol: float) -> list[str]:
    head = ["FOM cost of", "relative change between successive n", "observed order p "
            "(change ∝ n⁻ᵖ, up to the smallest change)", "floor after it", "converges?"]
    body = []
    for key, entry in conv.items():
        method, _, d = key.partition("/")
        label = ("uncontrolled" if key == "uncontrolled"
                 else f"{METHOD_NAMES[method]} {DEPLOYMENTS[d]}")
        changes = ", ".join(f"{c['from']}→{c['to']}: {c['change']:.2e}" for c in entry["changes"])
        order = entry["observed_order"]
        body.append([label, changes or "–", "–" if order is None else f"{order:.2f}",
                     "–" if entry["floor"] is None else f"{entry['floor']:.1e}",
                     format_value(entry["converges"])])
    rule = (f"Verdict rule: the relative change between the two finest meshes is below {tol:g}.")
    return markdown_table(head, body) + ["", rule]


def comparison_lines(comp: dict) -> list[str]:
    lines = []
    for d, entry in comp.items():
        parts = [f"n = {r['n']}: BT {r['bt']:.5g}, LQG-BT {r['lqgbt']:.5g} (LQG-BT/BT − 1 = "
                 f"{100 * r['gap']:+.2f} %, lower: {METHOD_NAMES.get(r['lower'], r['lower'])})"
                 for r in entry["meshes"]]
        verdict = "holds" if entry["holds"] else "does not hold"
        lines.append(f"- {DEPLOYMENTS[d]}: " + "; ".join(parts) + f". The ordering {verdict} "
                     "on these meshes.")
    return lines


def report(jobs: list[dict], clock: str, min_n: int, tol: float) -> tuple[str, dict]:
    """The markdown report and its numbers."""
    methods, names = methods_in(jobs), phase_names(jobs)
    fitted = fits(jobs, clock, min_n)
    conv, comp = convergence(jobs, methods, tol), comparison(jobs, methods)
    env = [f"- n = {job['n']}: N = {job['horizon']}, dt = {job['dt']:g}, r = {job['order']}, "
           f"load average at start {job['environment']['load_average'][0]:.2f}, "
           f"{job['environment']['cpu_count']} cores, torch threads "
           f"{job['environment']['torch_threads']}, status {job.get('status', 'complete')}"
           for job in jobs]
    lines = (["# Large-scale study: reduce-then-solve on the mesh-consistent Burgers model", ""]
             + env + ["", "## Control: FOM costs of the r-order ROM controllers", ""]
             + cost_table(jobs, methods) + ["", "## Balancing", ""]
             + reduction_table(jobs, methods) + ["", "## Phases", ""]
             + phase_tables(jobs, names) + ["", "## Fitted exponents", ""]
             + fit_table(fitted, clock, min_n) + ["", "## Mesh convergence", ""]
             + convergence_lines(conv, tol) + ["", "## BT against LQG-BT on the finest meshes",
                                               ""]
             + (comparison_lines(comp) or ["(needs both methods)"]))
    summary = {"jobs": [job["job_dir"] for job in jobs], "n": [job["n"] for job in jobs],
               "clock": clock, "fit_min_n": min_n, "fits": fitted, "convergence": conv,
               "comparison": comp, "tol": tol}
    return "\n".join(lines) + "\n", summary


# -- figures ---------------------------------------------------------------------------------
def plot_times(jobs: list[dict], fitted: dict, clock: str):
    """Log-log time of every phase against n, fitted lines dashed (exponent in the legend)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.0, 5.5))
    colors = plt.get_cmap("tab20").colors  # 13 phases: no colour twice
    for i, name in enumerate(fitted):
        pts = [(job["n"], job["phases"][name][CLOCKS[clock]]) for job in jobs
               if name in job["phases"]]
        fit = fitted[name]["tail"] or fitted[name]["all"]
        label = name if fit is None else f"{name} (p = {fit['exponent']:.2f})"
        style = "-" if not name.startswith("lqgbt/") else ":"
        ax.loglog(*zip(*pts, strict=True), style, marker="o", ms=4,
                  color=colors[i % len(colors)], label=label)
        if fit is not None:
            xs = [fit["n_min"], fit["n_max"]]
            ax.loglog(xs, [fit["prefactor"] * x ** fit["exponent"] for x in xs], "--", lw=0.8,
                      color=colors[i % len(colors)])
    ax.set_xlabel("n (FOM states)")
    ax.set_ylabel(f"{clock} time per phase [s]")
    ax.set_title("Large-scale study: time of each phase (dashed: power-law fit)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_costs(jobs: list[dict], methods: list[str]):
    """FOM cost against n of every (method, deployment), and the FOM iLQR reference."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    for m in methods:
        for d, label in DEPLOYMENTS.items():
            series = [(n, j) for n, j in cost_series(jobs, m, d) if math.isfinite(j)]
            if series:
                ax.semilogx(*zip(*series, strict=True), "-" if d == "open_loop" else "--",
                            marker="o", label=f"{METHOD_NAMES[m]}, {label}")
    ref = [(job["n"], number(job["fom_ilqr"]["cost"])) for job in jobs if "fom_ilqr" in job]
    if ref:
        ax.semilogx(*zip(*ref, strict=True), "k*", ms=9, ls="none", label="iLQR on the FOM")
    ax.set_xlabel("n (FOM states)")
    ax.set_ylabel("FOM cost J(x, u)")
    ax.set_title("ROM controllers on the full model across meshes")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig


def write(jobs: list[dict], out: Path, clock: str = "cpu", min_n: int = 1000,
          tol: float = 1e-2) -> tuple[str, dict]:
    """large_scale.md, large_scale.json and the two figures under ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    md, summary = report(jobs, clock, min_n, tol)
    (out / "large_scale.md").write_text(md)
    (out / "large_scale.json").write_text(json.dumps(to_jsonable(summary), indent=2))
    for fig, name in ((plot_times(jobs, summary["fits"], clock), "fig_large_scale_times"),
                      (plot_costs(jobs, methods_in(jobs)), "fig_large_scale_costs")):
        fig.savefig(out / f"{name}.png", dpi=120)
        plt.close(fig)
    return md, summary


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu",
                        help="the time that the fits and the figure use (tables give both)")
    parser.add_argument("--fit-min-n", type=int, default=1000,
                        help="smallest n of the 'tail' fits (small n: fixed overheads)")
    parser.add_argument("--tol", type=float, default=1e-2,
                        help="relative change of a FOM cost that counts as converged")
    args = parser.parse_args(argv)
    jobs = read_jobs(args.dirs)
    if not jobs:
        print(f"no large_scale results.json under {[str(d) for d in args.dirs]}",
              file=sys.stderr)
        return 1
    md, _ = write(jobs, args.out or args.dirs[0], args.clock, args.fit_min_n, args.tol)
    print(md)
    return 0
