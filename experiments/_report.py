"""The reproduction report: the thesis's Section 4.3 numbers and claims next to ours."""

from __future__ import annotations

import math

# Section 4.3.3 (r = 5, tol 3e-5) and the qualitative claims of 4.3.1-4.3.3.
THESIS = {
    "bt": {"rom_cost": 77.3, "fom_cost": 165.7, "iterations": 168},
    "lqgbt": {"rom_cost": 48.5, "fom_cost": 130.9, "iterations": 278},
}


def _monotone(history) -> bool:
    h = [float(v) for v in history]
    return all(b <= a * (1 + 1e-12) for a, b in zip(h, h[1:], strict=False))


def _pairs(values, start: int, count: int = 8, rtol: float = 0.1) -> bool:
    """values[start], values[start+1] ... come in near-equal pairs (relative gap < rtol)."""
    v = [float(x) for x in values[start:start + 2 * count]]
    return all(abs(a - b) <= rtol * a for a, b in zip(v[0::2], v[1::2], strict=False))


def claims(results: dict) -> list[tuple[str, str, str, bool]]:
    """(claim, thesis, ours, holds) for every qualitative statement we can measure."""
    hsv, ol, cl = results["hsv"], results["open_loop"], results["closed_loop"]
    ab = results.get("thesis_linearization")
    bt_e, lq_e = ol["errors"]["bt"], ol["errors"]["lqgbt"]
    orders = sorted(int(r) for r in bt_e)
    bt_better = [r for r in orders if bt_e[str(r)] <= lq_e[str(r)]]
    rows = []
    n_exact = hsv["bt"]["num_exact"]
    rows.append(("BT HSVs: one unpaired leading value, then pairs (Fig. 4.3a)",
                 "yes", f"{n_exact} mode kept exactly (σ = ∞), then pairs: "
                 f"{_pairs(hsv['bt']['singular_values'], n_exact)}",
                 n_exact == 1 and _pairs(hsv["bt"]["singular_values"], n_exact)))
    lq = hsv["lqgbt"]["normalized"]
    bt = hsv["bt"]["normalized"]
    rows.append(("LQG-BT values decay much more slowly than BT's (Fig. 4.3b)", "yes",
                 f"σ₁₁/σ₁: LQG-BT {lq[10]:.2g} vs BT {bt[10]:.2g}", lq[10] > 10 * bt[10]))
    rows.append(("LQG-BT values: first unpaired, then pairs (Fig. 4.3b)", "yes",
                 f"pairs from the 2nd: {_pairs(lq, 1)}", _pairs(lq, 1)))
    rows.append(("Open loop: BT more accurate than LQG-BT (Fig. 4.4)", "all orders",
                 f"BT better at {len(bt_better)} of {len(orders)} orders",
                 len(bt_better) == len(orders)))
    e7, e25 = bt_e.get("7"), bt_e.get("25")
    if e7 is not None and e25 is not None:
        rows.append(("Open loop: BT gains little beyond r = 7", "yes",
                     f"e_7 = {e7:.2g}, e_25 = {e25:.2g}", e7 < 0.05))
    if "5" in bt_e:
        rows.append(("Order-5 ROM visually indistinguishable from the FOM (Figs. 4.5-4.6)",
                     "yes", f"BT e_5 = {bt_e['5']:.2g}, LQG-BT e_5 = {lq_e['5']:.2g}",
                     bt_e["5"] < 0.02))
    for name, res in (("consistent linearization", cl), ("thesis linearization", ab)):
        if res is None:
            continue
        mono = all(_monotone(res[m]["cost_history"]) for m in ("bt", "lqgbt"))
        rows.append((f"ROM cost decreases every iteration (Fig. 4.7), {name}", "yes",
                     str(mono), mono))
        lq_wins = res["lqgbt"]["fom_cost"] < res["bt"]["fom_cost"]
        rows.append((f"LQG-BT beats BT on the FOM cost, {name}", "130.9 < 165.7",
                     f"{res['lqgbt']['fom_cost']:.1f} vs {res['bt']['fom_cost']:.1f}", lq_wins))
        ratios = [res[m]["fom_cost"] / res[m]["rom_cost"] for m in ("bt", "lqgbt")]
        rows.append((f"FOM cost is 2-3x the ROM cost, {name}", "2.1x, 2.7x",
                     ", ".join(f"{q:.2f}x" for q in ratios), all(2 <= q <= 3 for q in ratios)))
    return rows


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    return str(v)


def reproduction_table(results: dict) -> str:
    """Markdown: the published numbers, ours with both linearizations, and the claims."""
    cl, ab = results["closed_loop"], results.get("thesis_linearization")
    lines = ["| quantity (r = 5) | thesis | ours: consistent linearization | "
             "ours: thesis linearization (ablation) |", "|---|---|---|---|"]
    for m, label in (("bt", "BT"), ("lqgbt", "LQG-BT")):
        for key, what in (("rom_cost", "ROM cost J(x_r, u_r)"), ("fom_cost", "FOM cost J(x, u_r)"),
                          ("iterations", "iLQR iterations")):
            ours = _fmt(cl[m][key])
            abl = _fmt(ab[m][key]) if ab else "–"
            lines.append(f"| {label} {what} | {THESIS[m][key]} | {ours} | {abl} |")
    if "fom_ilqr" in cl:
        f = cl["fom_ilqr"]
        lines.append(f"| iLQR on the FOM itself: cost (iterations, wall time) | – | "
                     f"{f['cost']:.4g} ({f['iterations']} it, {f['wall_time_s']:.1f} s) | – |")
    lines.append(f"| uncontrolled FOM cost | – | {cl['uncontrolled_cost']:.4g} | – |")
    lines += ["", "| claim | thesis | ours | holds |", "|---|---|---|---|"]
    for claim, thesis, ours, holds in claims(results):
        lines.append(f"| {claim} | {thesis} | {ours} | {'yes' if holds else 'no'} |")
    errors = results["open_loop"]["errors"]
    orders = sorted(int(r) for r in errors["bt"])
    lines += ["", "| open-loop error ‖y−y_r‖/‖y‖, order | " + " | ".join(map(str, orders)) + " |",
              "|---" * (len(orders) + 1) + "|"]
    for m in ("bt", "lqgbt"):
        lines.append(f"| {m.upper()} | " + " | ".join(f"{errors[m][str(r)]:.2g}" for r in orders)
                     + " |")
    return "\n".join(lines) + "\n"
