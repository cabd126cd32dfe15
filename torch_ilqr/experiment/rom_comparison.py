"""Which ROM family controls Burgers best, and which stays bounded at every order?

Every (method, order) ROM of ``rom_comparison.methods`` x ``rom.orders`` (``rom_families``) is
one member of a single zero-padded batch, so each metric is one batched computation:

* open loop: the thesis's inputs u_i = a sin(i t) on FOM and ROMs, e_r = ||y − y_r|| / ||y||,
  and the first time a ROM's state is non-finite (blow-up) or its max |x_r| exceeds
  ``blowup_factor`` times the FOM's (bounded = neither);
* control: iLQR on the ROMs from zero controls (iterations), the ROM's controls applied open
  loop to the FOM and its LQR gains as feedback on Wᵀx (FOM costs), iLQR on the FOM as the
  reference; set-up seconds per method.

python experiments/burgers_rom_comparison.py
    results.json, rom_comparison.md, fig_rom_open_loop_errors.png, fig_rom_fom_cost_*.png, tb/
"""

from __future__ import annotations

import math

import torch
from omegaconf import DictConfig

from torch_ilqr import plotting
from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import build_problem, log, solve
from torch_ilqr.experiment.burgers import sine_inputs
from torch_ilqr.experiment.controllers import (
    controller_from,
    deploy,
    finite_or_inf,
    fom_ilqr,
)
from torch_ilqr.experiment.outputs import Outputs, timed
from torch_ilqr.experiment.rom_families import FAMILY_NAMES, family_batch
from torch_ilqr.experiment.tables import cost_cell, format_value, markdown_table


def open_loop_metrics(cfg: DictConfig, problem, batch) -> dict:
    """Per member: output error, blow-up time (None if bounded), bounded flag."""
    U = sine_inputs(problem, cfg.open_loop.amplitude)
    X = problem.dynamics.rollout(problem.x0, U)
    Y = problem.system.output(X)
    rom = batch.problem
    K = len(batch.members)
    Xr = rom.dynamics.rollout(rom.x0, U.expand(K, *U.shape))
    Yr = rom.system.output(Xr)
    limit = cfg.rom_comparison.blowup_factor * float(X.abs().max())
    lifted = rom.system.lift(Xr)
    bad = ~torch.isfinite(lifted).all(-1) | (lifted.abs().amax(-1) > limit)  # (K, N+1)
    err = (Y - Yr).flatten(1).norm(dim=1) / Y.norm()
    rows = []
    for k in range(K):
        blown = bool(bad[k].any())
        first = float(problem.times[int(bad[k].nonzero()[0])]) if blown else None
        e = float(err[k])
        rows.append({"error": e if math.isfinite(e) and not blown else math.inf,
                     "blowup_time": first, "bounded": not blown})
    return {"rows": rows, "fom_max_abs_state": float(X.abs().max())}


def control_metrics(cfg: DictConfig, out: Outputs, problem, batch) -> dict:
    """iLQR on every ROM at once, then open loop and ROM-gain feedback on the FOM."""
    rom = batch.problem
    res = solve(rom, cfg, logger=out.solver_logger("rom_cost"),
                max_iter=cfg.rom_comparison.max_iter)
    ctrl = controller_from(cfg, problem, rom, res)
    rolls = deploy(problem, ctrl)
    costs = {name: finite_or_inf(roll.cost) for name, roll in rolls.items()}
    statuses = res.statuses()
    rows = []
    for k in range(len(batch.members)):
        planned = int(res.iterations[k]) > 0
        rows.append({"rom_cost": finite_or_inf(res.cost[k])[0],
                     "iterations": int(res.iterations[k]), "status": statuses[k].name.lower(),
                     **{n: (v[k] if planned else math.inf) for n, v in costs.items()}})
    return {"rows": rows, "solve_s": res.wall_time}


def _best(by: dict, orders, key: str) -> str:
    """The smallest value of ``key`` over the orders, with its order (ties: lowest r)."""
    v, r = min((by[str(r)][key], r) for r in orders)
    return f"{cost_cell(v)} ({r})" if math.isfinite(v) else "∞"


def table(results: dict, methods: list[str], orders: list[int]) -> str:
    """One summary table: per method, the bounded orders and the best of each criterion."""
    head = ["method", f"bounded orders (of {len(orders)})", "first blow-up (r: t)",
            "best e_r (r)", "best FOM cost, open loop (r)", "best FOM cost, feedback (r)",
            "median ROM iLQR it.", "set-up s"]
    body = []
    for m in methods:
        by = results["by_method"][m]
        bounded = [r for r in orders if by[str(r)]["bounded"]]
        blown = [(r, by[str(r)]["blowup_time"]) for r in orders if not by[str(r)]["bounded"]]

        its = sorted(by[str(r)]["iterations"] for r in orders)
        body.append([FAMILY_NAMES[m], str(len(bounded)),
                     f"{blown[0][0]}: {blown[0][1]:.2f} s" if blown else "none",
                     *(_best(by, orders, k) for k in ("error", "open_loop", "feedback")),
                     str(its[len(its) // 2]), f"{results['setup_s'][m]:.2f}"])
    lines = markdown_table(head, body)
    fom = results.get("fom_ilqr")
    if fom:
        lines.append(f"\niLQR on the FOM: cost {cost_cell(fom['cost'])} ({fom['iterations']} "
                     f"it, {fom['wall_time_s']:.1f} s); uncontrolled FOM cost "
                     f"{cost_cell(results['uncontrolled_cost'])}.")
    untrusted = sorted(int(r) for r, d in results.get("opinf_fit", {}).items() if d != "ok")
    if untrusted:
        lines.append(f"\nOpInf fits not to be trusted at orders {untrusted} (results.json "
                     "`opinf_fit` says why: a regularizer at the edge of its grid shrinks the "
                     "ROM towards one without dynamics, whose rows then repeat across orders).")
    lines += ["", "Per order (e_r / FOM cost open loop / FOM cost feedback; ∞ = blew up):", ""]
    per = [[str(r)] + ["/".join(format_value(results["by_method"][m][str(r)][k], 3,
                                             infinite="∞")
                                for k in ("error", "open_loop", "feedback")) for m in methods]
           for r in orders]
    lines += markdown_table(["r"] + [FAMILY_NAMES[m] for m in methods], per)
    return "\n".join(lines) + "\n"


def _figures(out: Outputs, results: dict, methods, orders) -> None:
    by = results["by_method"]
    series = {FAMILY_NAMES[m]: {r: by[m][str(r)]["error"] for r in orders} for m in methods}
    out.figure(plotting.plot_errors_by_order(series, title="Open loop ||y − y_r|| / ||y||, "
                                             "u = 0.1 sin(i t)"), "fig_rom_open_loop_errors")
    ref = {"iLQR on the FOM": results["fom_ilqr"]["cost"]} if "fom_ilqr" in results else {}
    for key, label in (("open_loop", "ROM open-loop control"), ("feedback", "ROM-gain feedback")):
        series = {FAMILY_NAMES[m]: {r: by[m][str(r)][key] for r in orders} for m in methods}
        out.figure(plotting.plot_series(series, ref, xlabel="ROM order r",
                                        ylabel="FOM cost J(x, u)",
                                        title=f"FOM cost of the {label}"),
                   f"fig_rom_fom_cost_{key}")


def run(cfg: DictConfig, out_dir) -> dict:
    dtype = setup(cfg)
    out, problem = Outputs(cfg, out_dir), build_problem(cfg.system, dtype)
    methods = list(cfg.rom_comparison.methods)
    orders = sorted(int(r) for r in cfg.rom.orders)
    batch, build_s = timed(family_batch, cfg, problem, methods, orders)
    log.info("%d ROMs built in %.1f s (set-up per method: %s)", len(batch.members), build_s,
             {m: round(s, 2) for m, s in batch.setup_s.items()})
    ol = open_loop_metrics(cfg, problem, batch)
    cl = control_metrics(cfg, out, problem, batch)
    results: dict = {"orders": orders, "methods": methods, "setup_s": batch.setup_s,
                     "training_rollouts_s": batch.training_s, "rom_solve_s": cl["solve_s"],
                     "opinf_regularization": batch.regularization,
                     "opinf_fit": {r: d or "ok" for r, d in batch.fit_diagnoses.items()},
                     "by_method": {}}
    for k, (m, r) in enumerate(batch.members):
        row = {**ol["rows"][k], **cl["rows"][k]}
        results["by_method"].setdefault(m, {})[str(r)] = row
        for key in ("error", "open_loop", "feedback"):
            if math.isfinite(row[key]):
                out.scalar(f"{m}/{key}", row[key], r)
    zero = problem.zero_controls()
    results["uncontrolled_cost"] = float(problem.cost.evaluate(
        problem.dynamics.rollout(problem.x0, zero), zero))
    if cfg.closed_loop.fom_baseline:
        results["fom_ilqr"], _ = fom_ilqr(cfg, problem, out.solver_logger("fom_ilqr/cost"))
    _figures(out, results, methods, orders)
    text = table(results, methods, orders)
    (out.dir / "rom_comparison.md").write_text(text)
    log.info("results (%s):\n%s", out.dir / "rom_comparison.md", text)
    metrics = {f"{m}_bounded_orders": sum(row["bounded"] for row in results["by_method"][m]
                                          .values()) for m in methods}
    out.finish(results, metrics)
    return results
