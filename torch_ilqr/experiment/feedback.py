"""Beyond the thesis: what a control engineer would deploy on the full Burgers model.

iLQR on the r = 5 BT and LQG-BT ROMs, then on the FOM (backward Euler): the ROM's open-loop
control (what the thesis calls closed loop), the ROM's time-varying LQR gains acting on Wᵀx
(feedback), and receding-horizon iLQR on the ROM from Wᵀx (MPC), against iLQR on the FOM itself;
plus open loop and feedback for every order of rom.orders (one zero-padded batch per method).

python experiments/burgers_feedback.py
    results.json: bt, lqgbt -> open_loop, feedback, mpc (FOM costs), ..., by_order;
                  fom_ilqr -> cost, wall_time_s, iterations
    feedback.md, fig_feedback_by_order.png, fig_feedback_output_norm.png,
    fig_mpc_resolve_times.png, tb/
"""

from __future__ import annotations

import math

from omegaconf import DictConfig, OmegaConf

from torch_ilqr import plotting
from torch_ilqr.experiment.builders import METHOD_NAMES, log
from torch_ilqr.experiment.controllers import (
    LABELS,
    deploy,
    finite_or_inf,
    fom_ilqr,
    mpc_timing,
    rom_controller,
    run_mpc,
    start,
)
from torch_ilqr.experiment.outputs import Outputs
from torch_ilqr.experiment.tables import cost_cell, gap


def main_order(cfg: DictConfig, out: Outputs, problem, method: str, best, norms: dict) -> dict:
    """The r = rom.order controller on the FOM: open loop, feedback, MPC; with timings."""
    order = int(cfg.rom.order)
    ctrl = rom_controller(cfg, problem, method, [order],
                          logger=out.solver_logger(f"{method}/rom_cost"))
    res = ctrl.result
    rolls = deploy(problem, ctrl)
    entry = {"order": order, "rom_cost": finite_or_inf(res.cost)[0],
             "rom_iterations": int(res.iterations), "rom_status": res.statuses()[0].name.lower(),
             "rom_solve_s": res.wall_time, "gains_s": ctrl.gains_s,
             "reduction_s": ctrl.reduction_s}
    for name, roll in rolls.items():
        entry[name] = finite_or_inf(roll.cost)[0]
        label = f"{METHOD_NAMES[method]} {LABELS[name]}"
        norms[label] = problem.system.output(roll.X[0]).norm(dim=-1)
    if cfg.mpc.enabled:
        mpc = run_mpc(cfg, problem, ctrl)
        entry["mpc"] = finite_or_inf(mpc.cost)[0]
        entry["mpc_timing"] = mpc_timing(mpc, problem.dt, cfg.mpc.interval)
        entry["mpc_resolve_times_s"] = mpc.solve_times
        entry["mpc_resolve_steps"] = mpc.solve_steps
        norms[f"{METHOD_NAMES[method]} MPC"] = problem.system.output(mpc.rollout.X[0]).norm(dim=-1)
        for t, s in zip(mpc.solve_steps.tolist(), mpc.solve_times.tolist(), strict=True):
            out.scalar(f"mpc/{method}/resolve_s", s, t)
    for name in ("open_loop", "feedback", "mpc"):
        if name in entry:
            out.scalar(f"deploy/{method}/{name}", entry[name])
    log.info("%s r=%d: ROM %.4g (%d it, %.2f s); FOM: open loop %.4g, feedback %.4g, MPC %s "
             "(FOM iLQR %s)", method, order, entry["rom_cost"], entry["rom_iterations"],
             entry["rom_solve_s"], entry["open_loop"], entry["feedback"],
             cost_cell(entry.get("mpc", "–")), cost_cell(best) if best else "–")
    return entry


def sweep(cfg: DictConfig, out: Outputs, problem, method: str, orders: list[int]) -> dict:
    """Open loop and feedback (and MPC with mpc.sweep) on the FOM for every order, batched.

    A ROM whose rollout from Wᵀx0 is already non-finite under zero control leaves iLQR no
    plan: its entries are inf with rom_status 'diverged' and rom_iterations 0.
    """
    ctrl = rom_controller(cfg, problem, method, orders, max_iter=cfg.feedback.sweep_max_iter,
                          logger=out.solver_logger(f"sweep/{method}/rom_cost"))
    res = ctrl.result
    rolls = deploy(problem, ctrl)
    costs = {name: finite_or_inf(roll.cost) for name, roll in rolls.items()}
    if cfg.mpc.sweep:
        costs["mpc"] = finite_or_inf(run_mpc(cfg, problem, ctrl).cost)
    by_order = {}
    for k, r in enumerate(orders):
        planned = int(res.iterations[k]) > 0
        row = {"rom_cost": finite_or_inf(res.cost[k])[0], "rom_iterations": int(res.iterations[k]),
               "rom_status": res.statuses()[k].name.lower()}
        for name, values in costs.items():
            row[name] = values[k] if planned else math.inf
            out.scalar(f"sweep/{method}/{name}", row[name], r)
        by_order[str(r)] = row
    blown = [r for r in orders if not math.isfinite(by_order[str(r)]["feedback"])]
    if blown:
        log.warning("%s: orders without a finite feedback closed loop: %s", method, blown)
    return by_order


def tables(results: dict, methods: list[str]) -> str:
    best = results.get("fom_ilqr", {}).get("cost")
    lines = [f"| r = {results['order']} | ROM cost | FOM cost, open loop (thesis) | FOM cost, "
             "feedback | FOM cost, MPC | ROM iLQR | MPC re-solves: mean / max s (budget) |",
             "|---|---|---|---|---|---|---|"]
    for m in methods:
        e = results[m]
        t = e.get("mpc_timing")
        timing = (f"{t['resolves']}: {t['mean_resolve_s']:.3f} / {t['max_resolve_s']:.3f} "
                  f"({t['budget_s']:.2f})") if t else "–"
        cells = [f"{cost_cell(e[k])} ({gap(e[k], best)})" if k in e else "–"
                 for k in ("open_loop", "feedback", "mpc")]
        lines.append(f"| {METHOD_NAMES[m]} | {cost_cell(e['rom_cost'])} | " + " | ".join(cells)
                     + f" | {e['rom_iterations']} it, {e['rom_solve_s']:.2f} s | {timing} |")
    if best is not None:
        f = results["fom_ilqr"]
        lines.append(f"| iLQR on the FOM | – | {cost_cell(best)} | – | – | {f['iterations']} it, "
                     f"{f['wall_time_s']:.1f} s | – |")
    orders = results["orders"]
    if orders and all("by_order" in results[m] for m in methods):
        names = [n for n in ("open_loop", "feedback", "mpc") if n in
                 results[methods[0]]["by_order"][str(orders[0])]]
        head = " | ".join(f"{METHOD_NAMES[m]} {LABELS[n]}" for m in methods for n in names)
        lines += ["", f"| order | {head} |", "|---" * (1 + len(methods) * len(names)) + "|"]
        for r in orders:
            cells = []
            for m in methods:
                row = results[m]["by_order"][str(r)]
                for n in names:
                    note = "" if row["rom_iterations"] else " (ROM diverged)"
                    cells.append(cost_cell(row[n]) + note)
            lines.append(f"| {r} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run(cfg, out_dir):
    out, problem, methods = start(cfg, out_dir)
    orders = sorted(int(r) for r in cfg.rom.orders)
    results: dict = {"order": int(cfg.rom.order), "orders": orders,
                     "mpc_settings": OmegaConf.to_container(cfg.mpc, resolve=True)}
    norms: dict = {}
    best = None
    if cfg.closed_loop.fom_baseline:
        with out.phase("fom_ilqr"):
            results["fom_ilqr"], fom = fom_ilqr(cfg, problem,
                                                out.solver_logger("fom_ilqr/cost"))
        best = results["fom_ilqr"]["cost"]
        norms["FOM iLQR"] = problem.system.output(fom.X).norm(dim=-1)
    for method in methods:
        with out.phase(method):
            results[method] = main_order(cfg, out, problem, method, best, norms)
        if orders:
            with out.phase(f"{method}/by_order"):
                results[method]["by_order"] = sweep(cfg, out, problem, method, orders)
    if orders:
        series = {f"{METHOD_NAMES[m]} {LABELS[n]}": {int(r): row[n] for r, row in
                                               results[m]["by_order"].items()}
                  for m in methods for n in ("open_loop", "feedback", "mpc")
                  if n in results[m]["by_order"][str(orders[0])]}
        out.figure(plotting.plot_series(series, {"iLQR on the FOM": best} if best else {},
                               xlabel="ROM order r", ylabel="FOM cost J(x, u)",
                               title="ROM controllers on the full model"),
                   "fig_feedback_by_order")
    out.figure(plotting.plot_norms(problem.times, norms, ylabel="||y(t)||₂",
                                   title=f"FOM outputs, r = {cfg.rom.order} controllers"),
               "fig_feedback_output_norm")
    timed = {METHOD_NAMES[m]: results[m]["mpc_resolve_times_s"] for m in methods
             if "mpc_resolve_times_s" in results[m]}
    if timed:
        steps = results[methods[0]]["mpc_resolve_steps"]
        fig = plotting.plot_norms(steps * problem.dt, timed, ylabel="seconds per re-solve",
                                  title="MPC re-solve times (dashed: real-time budget M·dt)")
        fig.axes[0].axhline(cfg.mpc.interval * problem.dt, color="k", ls="--", lw=1)
        out.figure(fig, "fig_mpc_resolve_times")
    table = tables(results, methods)
    (out.dir / "feedback.md").write_text(table)
    log.info("results (%s):\n%s", out.dir / "feedback.md", table)
    metrics = {f"{m}_{k}": results[m][k] for m in methods
               for k in ("open_loop", "feedback", "mpc") if k in results[m]
               and math.isfinite(results[m][k])}
    if best is not None:
        metrics["fom_ilqr_cost"] = best
    out.finish(results, metrics)
    return results
