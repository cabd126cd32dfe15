"""The reproduction report: the thesis's Section 4.3 numbers and claims next to ours."""

from __future__ import annotations

import math

from torch_ilqr.experiment.builders import METHOD_NAMES
from torch_ilqr.experiment.tables import format_value

# Section 4.3.3 (r = 5, tol 3e-5) and the qualitative claims of 4.3.1-4.3.3.
THESIS = {
    "bt": {"rom_cost": 77.3, "fom_cost": 165.7, "iterations": 168},
    "lqgbt": {"rom_cost": 48.5, "fom_cost": 130.9, "iterations": 278},
}


def _pairs(values, start: int, count: int = 8, rtol: float = 0.1) -> int:
    """How many of values[start:start+2·count] come in near-equal pairs (relative gap < rtol)."""
    v = [float(x) for x in values[start:start + 2 * count]]
    return sum(abs(a - b) <= rtol * a for a, b in zip(v[0::2], v[1::2], strict=False))


def claims(results: dict) -> list[tuple[str, str, str, bool]]:
    """(claim, thesis, ours, holds) for every qualitative statement we can measure."""
    hsv, cl = results["hsv"], results["closed_loop"]
    ab = results.get("thesis_linearization")
    errors = _errors(results)
    bt_e, lq_e = errors["bt"], errors["lqgbt"]
    orders = sorted(int(r) for r in bt_e)
    rows = []
    n_exact = hsv["bt"]["num_exact"]
    bt_pairs = _pairs(hsv["bt"]["singular_values"], n_exact)
    rows.append(("BT HSVs: one unpaired leading value, then pairs (Fig. 4.3a)", "yes",
                 f"{n_exact} mode kept exactly (σ = ∞); then {bt_pairs} of 8 pairs within 10 %",
                 n_exact == 1 and bt_pairs >= 7))
    lq, bt = hsv["lqgbt"]["normalized"], hsv["bt"]["normalized"]
    rows.append(("LQG-BT values decay much more slowly than BT's (Fig. 4.3b)", "yes",
                 f"σ₁₁/σ₁: LQG-BT {lq[10]:.2g} vs BT {bt[10]:.2g}", lq[10] > 5 * bt[10]))
    lq_pairs = _pairs(lq, 1)
    rows.append(("LQG-BT values: first unpaired, then pairs (Fig. 4.3b)", "yes",
                 f"{lq_pairs} of 8 pairs within 10 % from the 2nd value", lq_pairs >= 7))
    blown = {m: [r for r in orders if not math.isfinite(errors[m][str(r)])]
             for m in ("bt", "lqgbt")}
    rows.append(("Every ROM of order 1..25 stays bounded in open loop (Fig. 4.4)", "yes",
                 f"blow-ups: BT r = {blown['bt'] or 'none'}, LQG-BT r = {blown['lqgbt'] or 'none'}",
                 not blown["bt"] and not blown["lqgbt"]))
    low = [r for r in orders if r < 19 and math.isfinite(lq_e[str(r)])]
    worse = [r for r in low if lq_e[str(r)] > bt_e[str(r)]]
    rows.append(("Open loop: LQG-BT much less accurate than BT, especially below r = 19", "yes",
                 f"LQG-BT worse at every bounded order < 19 ({len(worse)} of {len(low)}); "
                 "the rest blew up", len(worse) == len(low)))
    finite_hi = [bt_e[str(r)] for r in orders if r > 7 and math.isfinite(bt_e[str(r)])]
    if "7" in bt_e and finite_hi:
        best = min(finite_hi)
        rows.append(("Open loop: BT gains little beyond r = 7", "yes",
                     f"e_7 = {bt_e['7']:.2g}, best bounded r > 7: {best:.2g}",
                     best > 0.5 * bt_e["7"]))
    if "5" in bt_e:
        rows.append(("Order-5 ROM visually indistinguishable from the FOM (Figs. 4.5-4.6)",
                     "yes", f"BT e_5 = {bt_e['5']:.2g}, LQG-BT e_5 = {lq_e['5']:.2g}",
                     bt_e["5"] < 0.02))
    for name, res in (("consistent linearization", cl), ("thesis linearization", ab)):
        if res is None:
            continue
        ups = {m: _increases(res[m]["cost_history"]) for m in ("bt", "lqgbt")}
        rows.append((f"ROM cost decreases every iteration (Fig. 4.7), {name}", "yes",
                     "increases: " + ", ".join(f"{METHOD_NAMES[m]} {u}" for m, u in ups.items()),
                     all(u == "none" for u in ups.values())))
        lq_wins = res["lqgbt"]["fom_cost"] < res["bt"]["fom_cost"]
        rows.append((f"LQG-BT beats BT on the FOM cost, {name}", "130.9 < 165.7",
                     f"{res['lqgbt']['fom_cost']:.1f} vs {res['bt']['fom_cost']:.1f}", lq_wins))
        ratios = [res[m]["fom_cost"] / res[m]["rom_cost"] for m in ("bt", "lqgbt")]
        rows.append((f"FOM cost is 2-3x the ROM cost, {name}", "2.1x, 2.7x",
                     ", ".join(f"{q:.2f}x" for q in ratios), all(2 <= q <= 3 for q in ratios)))
    return rows


def _errors(results: dict) -> dict[str, dict[str, float]]:
    """Open-loop errors as floats (results.json stores an infinite one as "inf")."""
    return {m: {r: float(e) for r, e in by.items()}
            for m, by in results["open_loop"]["errors"].items()}


def _increases(history) -> str:
    """'none', or how many iterations raised the cost and where the minimum was."""
    h = [float(v) for v in history]
    ups = sum(b > a * (1 + 1e-12) for a, b in zip(h, h[1:], strict=False))
    if not ups:
        return "none"
    i = min(range(len(h)), key=h.__getitem__)
    return f"{ups} (min {h[i]:.4g} at iteration {i}, final {h[-1]:.4g})"


def reproduction_table(results: dict) -> str:
    """Markdown: the published numbers, ours with both linearizations, and the claims."""
    cl, ab = results["closed_loop"], results.get("thesis_linearization")
    lines = ["| quantity (r = 5) | thesis | ours: consistent linearization | "
             "ours: thesis linearization (ablation) |", "|---|---|---|---|"]
    for m, label in METHOD_NAMES.items():
        for key, what in (("rom_cost", "ROM cost J(x_r, u_r)"), ("fom_cost", "FOM cost J(x, u_r)"),
                          ("iterations", "iLQR iterations")):
            ours = format_value(cl[m][key])
            abl = format_value(ab[m][key]) if ab else "–"
            lines.append(f"| {label} {what} | {THESIS[m][key]} | {ours} | {abl} |")
    if "fom_ilqr" in cl:
        f = cl["fom_ilqr"]
        lines.append(f"| iLQR on the FOM itself: cost (iterations, wall time) | – | "
                     f"{f['cost']:.4g} ({f['iterations']} it, {f['wall_time_s']:.1f} s) | – |")
    lines.append(f"| uncontrolled FOM cost | – | {cl['uncontrolled_cost']:.4g} | – |")
    lines += ["", "| claim | thesis | ours | holds |", "|---|---|---|---|"]
    for claim, thesis, ours, holds in claims(results):
        lines.append(f"| {claim} | {thesis} | {ours} | {'yes' if holds else 'no'} |")
    errors = _errors(results)
    orders = sorted(int(r) for r in errors["bt"])
    lines += ["", "| open-loop error ‖y−y_r‖/‖y‖, order | " + " | ".join(map(str, orders)) + " |",
              "|---" * (len(orders) + 1) + "|"]
    for m, label in METHOD_NAMES.items():
        lines.append(f"| {label} | " + " | ".join(f"{errors[m][str(r)]:.2g}" for r in orders)
                     + " |")
    return "\n".join(lines) + "\n"
