"""Section 4.3's Burgers experiments as functions of (cfg, outputs, problem) -> results dict,
shared by the single-result apps and the main job ``burgers.py``."""

from __future__ import annotations

import math

import torch
from _common import Outputs, log, make_solver, solve, timed
from _report import METHOD_NAMES
from omegaconf import DictConfig

import torch_ilqr as ti
from torch_ilqr import plotting

REDUCERS = {"bt": ti.reduction.balanced_truncation, "lqgbt": ti.reduction.lqg_balanced_truncation}


def methods_of(cfg: DictConfig) -> list[str]:
    method = cfg.rom.method
    if method == "both":
        return ["bt", "lqgbt"]
    if method not in REDUCERS:
        raise ValueError(f"rom.method must be bt, lqgbt or both for this app, got {method!r}")
    return [method]


def projection(problem, method: str, order: int) -> tuple[ti.reduction.Projection, float]:
    """BT or LQG-BT of the FOM's linear part (A, B, C) at ``order``; LQG-BT uses the cost's R."""
    fom = problem.system
    A, B, C = (M.detach().cpu().numpy() for M in (fom.A, fom.B, fom.C))
    kwargs = {"R": problem.cost.R.detach().cpu().numpy()} if method == "lqgbt" else {}
    return timed(REDUCERS[method], A, B, C, order, **kwargs)


def hankel_values(cfg: DictConfig, out: Outputs, problem, count: int = 30) -> dict:
    """Fig. 4.3: the normalized singular values of Lᵀ R for BT (a) and LQG-BT (b)."""
    results = {}
    for method in ("bt", "lqgbt"):
        proj, seconds = projection(problem, method, 1)
        sv = proj.singular_values
        finite = sv[~(sv == math.inf)]
        results[method] = {
            "singular_values": sv[:count], "normalized": (finite / finite[0])[:count],
            "num_exact": int(proj.num_exact), "time_s": seconds,
        }
        name = {"bt": "fig4_3a_bt_singular_values", "lqgbt": "fig4_3b_lqgbt_singular_values"}
        title = {"bt": "BT: Hankel singular values (Fig. 4.3a)",
                 "lqgbt": "LQG-BT: characteristic values (Fig. 4.3b)"}
        out.figure(plotting.plot_singular_values({method: sv}, count=count, title=title[method]),
                   name[method])
    log.info("BT HSVs (normalized): %s", [f"{v:.3g}" for v in results["bt"]["normalized"][:12]])
    log.info("LQG-BT values (normalized): %s",
             [f"{v:.3g}" for v in results["lqgbt"]["normalized"][:12]])
    return results


def sine_inputs(problem, amplitude: float) -> torch.Tensor:
    """u_k^(i) = amplitude · sin(i t_k), i = 1..m.  (N, m)"""
    t = problem.times[:-1, None]
    i = torch.arange(1, problem.dynamics.control_dim + 1, dtype=t.dtype)
    return amplitude * torch.sin(i * t)


def open_loop(cfg: DictConfig, out: Outputs, problem) -> dict:
    """Figs. 4.4-4.6: e_r = ||y − y_r|| / ||y|| over the whole trajectory, all orders batched."""
    orders = sorted(int(r) for r in cfg.rom.orders) or [int(cfg.rom.order)]
    U = sine_inputs(problem, cfg.open_loop.amplitude)
    X, fom_time = timed(problem.dynamics.rollout, problem.x0, U)
    Y = problem.system.output(X)
    errors, blowups, lifted, projs, members, red_times = {}, {}, {}, [], [], {}
    for method in methods_of(cfg):
        proj, red_times[method] = projection(problem, method, max(orders))
        projs += [proj.truncate(r) for r in orders]
        members += [(method, r) for r in orders]
    rom = ti.problems.reduce(problem, projs)
    Xr, rom_time = timed(rom.dynamics.rollout, rom.x0, U.expand(len(members), *U.shape))
    Yr = rom.system.output(Xr)
    finite = torch.isfinite(Yr).all(-1)  # (K, N+1): a quadratic ROM can blow up
    err = (Y - Yr).flatten(1).norm(dim=1) / Y.norm()
    err = torch.where(finite.all(-1), err, torch.full_like(err, math.inf))
    for k, (method, r) in enumerate(members):
        errors.setdefault(method, {})[str(r)] = float(err[k])
        if not finite[k].all():
            first = int((~finite[k]).nonzero()[0])
            blowups.setdefault(method, {})[str(r)] = float(problem.times[first])
        if r == cfg.open_loop.figure_order:
            lifted[method] = rom.system.lift(Xr)[k]
    times = {"reduction_s": red_times, "rom_batch_rollout_s": rom_time}
    xi = problem.system.nodes
    out.figure(plotting.plot_errors_by_order(
        {METHOD_NAMES[m]: {int(k): v for k, v in e.items()} for m, e in errors.items()},
        title="Open loop: ||y − y_r|| / ||y|| (Fig. 4.4)"), "fig4_4_open_loop_errors")
    out.figure(plotting.plot_space_time(problem.times, xi, X, title="FOM, u_i = 0.1 sin(i t) "
                                        "(Fig. 4.5)"), "fig4_5_fom_open_loop")
    for method, Z in lifted.items():
        title = f"{METHOD_NAMES[method]} ROM r = {cfg.open_loop.figure_order}, lifted (Fig. 4.6)"
        out.figure(plotting.plot_space_time(problem.times, xi, Z, title=title),
                   f"fig4_6_{method}_rom_open_loop")
    for method, e in errors.items():
        for r, v in e.items():
            out.scalar(f"open_loop/{method}_error", v, int(r))
    log.info("open-loop errors: %s", {m: {k: f"{v:.3g}" for k, v in e.items()}
                                      for m, e in errors.items()})
    if any(blowups.values()):
        log.warning("ROMs that blew up (order: time): %s", blowups)
    return {"errors": errors, "blowup_time": blowups, "orders": orders,
            "fom_rollout_s": fom_time, "times": times, "fom_max_abs_state": float(X.abs().max())}


def _fom_evaluation(problem, U: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Apply controls U (K, N, m) open loop to the FOM: its states (K, N+1, n) and costs (K,)."""
    X = problem.dynamics.rollout(problem.x0.expand(U.shape[0], -1), U)
    return X, problem.cost.evaluate(X, U)


def closed_loop(cfg: DictConfig, out: Outputs, problem, tag: str = "closed_loop") -> dict:
    """Figs. 4.7-4.9: iLQR on the ROMs, the controls applied to the FOM, and the FOM baseline.

    Every (method, order) pair is one member of a single zero-padded batch.
    """
    orders = sorted({int(r) for r in cfg.rom.orders} | {int(cfg.rom.order)})
    methods = methods_of(cfg)
    results: dict = {"orders": orders, "linearization": cfg.solver.linearization}
    projs, members, red_times = [], [], {}
    for method in methods:
        proj, red_times[method] = projection(problem, method, max(orders))
        projs += [proj.truncate(r) for r in orders]
        members += [(method, r) for r in orders]
    rom = ti.problems.reduce(problem, projs)
    res = solve(rom, cfg, logger=out.solver_logger(f"{tag}/rom_cost"))
    X_fom, J_fom = _fom_evaluation(problem, res.U)
    histories, fom_costs, y_norms, u_norms = {}, {}, {}, {}
    for method in methods:
        by_order = {}
        for r in orders:
            k = members.index((method, r))
            by_order[str(r)] = {
                "rom_cost": float(res.cost[k]), "fom_cost": float(J_fom[k]),
                "iterations": int(res.iterations[k]), "converged": bool(res.converged[k]),
                "status": res.statuses()[k].name.lower(),
            }
        k = members.index((method, int(cfg.rom.order)))
        main = by_order[str(cfg.rom.order)]
        results[method] = {**main, "order": int(cfg.rom.order), "wall_time_s": res.wall_time,
                           "reduction_time_s": red_times[method],
                           "cost_history": res.cost_history[: main["iterations"] + 1, k],
                           "by_order": by_order}
        histories[METHOD_NAMES[method]] = res.cost_history[: main["iterations"] + 1, k]
        fom_costs[METHOD_NAMES[method]] = main["fom_cost"]
        y_norms[METHOD_NAMES[method]] = problem.system.output(X_fom[k]).norm(dim=-1)
        u_norms[METHOD_NAMES[method]] = res.U[k].norm(dim=-1)
        out.scalar(f"{tag}/{method}/fom_cost", main["fom_cost"], main["iterations"])
        log.info("%s r=%d: ROM cost %.4g, FOM cost %.4g, %d iterations (%s)", method,
                 cfg.rom.order, main["rom_cost"], main["fom_cost"], main["iterations"],
                 main["status"])
    log.info("%d ROMs solved as one batch in %.2f s", len(members), res.wall_time)
    results["batch_wall_time_s"] = res.wall_time
    X0 = problem.dynamics.rollout(problem.x0, problem.zero_controls())
    y_norms["uncontrolled"] = problem.system.output(X0).norm(dim=-1)
    results["uncontrolled_cost"] = float(problem.cost.evaluate(X0, problem.zero_controls()))
    if cfg.closed_loop.fom_baseline:
        fom = make_solver(problem, cfg.solver, out.solver_logger(f"{tag}/fom_ilqr/cost"),
                          max_iter=cfg.closed_loop.fom_max_iter)
        res = fom.solve(problem.x0, problem.zero_controls())
        results["fom_ilqr"] = {"cost": float(res.cost), "iterations": int(res.iterations),
                               "converged": bool(res.converged), "wall_time_s": res.wall_time,
                               "status": res.statuses()[0].name.lower(),
                               "cost_history": res.cost_history}
        y_norms["FOM iLQR"] = problem.system.output(res.X).norm(dim=-1)
        u_norms["FOM iLQR"] = res.U.norm(dim=-1)
        log.info("FOM iLQR: cost %.4g, %d iterations, %.1f s", float(res.cost),
                 int(res.iterations), res.wall_time)
    suffix = "" if tag == "closed_loop" else f"_{tag}"
    out.figure(plotting.plot_cost_history(histories, fom_costs, title="ROM cost per iteration; "
                                          "dashed: FOM cost (Fig. 4.7)"), f"fig4_7_cost{suffix}")
    out.figure(plotting.plot_norms(problem.times, y_norms, ylabel="||y(t)||₂",
                                   title="FOM outputs under the ROM controls (Fig. 4.8)"),
               f"fig4_8_output_norm{suffix}")
    out.figure(plotting.plot_norms(problem.times[:-1], u_norms, ylabel="||u(t)||₂",
                                   title="Controls (Fig. 4.9)"), f"fig4_9_control_norm{suffix}")
    return results
