"""The scaling report's markdown: its tables, fit and verdict lines, and the report itself."""

from __future__ import annotations

from dataclasses import asdict

from torch_ilqr.experiment.scaling.measure import KINDS
from torch_ilqr.experiment.scaling.points import CLOCKS, LABELS, axis
from torch_ilqr.experiment.scaling.verdicts import (
    CLAIMS,
    MEMORY,
    SERIES,
    break_even,
    fits_for,
    largest_n,
    value,
)
from torch_ilqr.experiment.tables import format_value, markdown_table

THESIS = ("Sec. 2.2.1: O(N (n^2.4 + m^2.4)) per iteration (\"state of the art\" matrix "
          "multiplication and inversion); Sec. 1.2.1: per-iteration time \"increases "
          "quadratically\" with the dimension")


def cell(v) -> str:
    """A table cell of this report: 3 significant digits."""
    return format_value(v, 3)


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
