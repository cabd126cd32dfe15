"""Section 4.3's Burgers experiments as functions of (cfg, outputs, problem) -> results dict,
and the runs of the apps built from them: the main job (``run_main``: everything plus the
reproduction table), ``run_hsv`` (Fig. 4.3), ``run_open_loop`` (Figs. 4.4-4.6) and
``run_closed_loop`` (Figs. 4.7-4.9)."""

from __future__ import annotations

import math
import time

import torch
from omegaconf import DictConfig, OmegaConf

from torch_ilqr import plotting
from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import (
    METHOD_NAMES,
    build_problem,
    log,
    make_solver,
    methods_of,
    projection,
    rom_batch,
    solve,
)
from torch_ilqr.experiment.outputs import (
    Outputs,
    cached,
    library_fingerprint,
    solver_options,
    timed,
)
from torch_ilqr.experiment.reproduction import reproduction_table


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
    errors, blowups, lifted = {}, {}, {}
    batch = rom_batch(problem, methods_of(cfg), orders)
    rom, members, red_times = batch.problem, batch.members, batch.reduction_s
    Xr, rom_time = timed(rom.dynamics.rollout, rom.x0, U.expand(len(members), *U.shape))
    Yr = rom.system.output(Xr)
    finite = torch.isfinite(Yr).all(-1)  # (K, N+1): a quadratic ROM can blow up
    err = (Y - Yr).flatten(1).norm(dim=1) / Y.norm()
    err = torch.where(finite.all(-1), err, torch.full_like(err, math.inf))
    for k, (method, r) in enumerate(members):
        errors.setdefault(method, {})[str(r)] = float(err[k])
        if not finite[k].all():
            first = int((~finite[k]).nonzero()[0])
            blowups.setdefault(method, {})[str(r)] = round(float(problem.times[first]), 9)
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
    with out.phase(f"{tag}/reductions"):
        batch = rom_batch(problem, methods, orders)
    rom, members, red_times = batch.problem, batch.members, batch.reduction_s
    with out.phase(f"{tag}/rom_ilqr"):
        res = solve(rom, cfg, logger=out.solver_logger(f"{tag}/rom_cost"))
    with out.phase(f"{tag}/fom_evaluation"):
        X_fom, J_fom = _fom_evaluation(problem, res.U)
    histories, fom_costs, y_norms, u_norms = {}, {}, {}, {}
    for method in methods:
        by_order = {}
        for r in orders:
            k = batch.index(method, r)
            by_order[str(r)] = {
                "rom_cost": float(res.cost[k]), "fom_cost": float(J_fom[k]),
                "iterations": int(res.iterations[k]), "converged": bool(res.converged[k]),
                "status": res.statuses()[k].name.lower(),
            }
        k = batch.index(method, cfg.rom.order)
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
        with out.phase(f"{tag}/fom_ilqr"):
            fom, X, U = fom_baseline(cfg, out, problem, tag)
        results["fom_ilqr"] = fom
        y_norms["FOM iLQR"] = problem.system.output(X).norm(dim=-1)
        u_norms["FOM iLQR"] = U.norm(dim=-1)
        log.info("FOM iLQR: cost %.4g, %d iterations, %.1f s", fom["cost"], fom["iterations"],
                 fom["wall_time_s"])
    suffix = "" if tag == "closed_loop" else f"_{tag}"
    which = "" if tag == "closed_loop" else f"\n{tag.replace('_', ' ')} (ablation)"
    out.figure(plotting.plot_cost_history(histories, fom_costs, title="ROM cost per iteration; "
                                          f"dashed: FOM cost (Fig. 4.7){which}"),
               f"fig4_7_cost{suffix}")
    out.figure(plotting.plot_norms(problem.times, y_norms, ylabel="||y(t)||₂",
                                   title=f"FOM outputs under the ROM controls (Fig. 4.8){which}"),
               f"fig4_8_output_norm{suffix}")
    out.figure(plotting.plot_norms(problem.times[:-1], u_norms, ylabel="||u(t)||₂",
                                   title=f"Controls (Fig. 4.9){which}"),
               f"fig4_9_control_norm{suffix}")
    return results


def fom_baseline(cfg: DictConfig, out: Outputs, problem, tag: str):
    """iLQR on the FOM from zero controls: (its results entry, X (N+1, n), U (N, m)), read
    from the on-disk cache when the same problem, solver options and library code ran before
    (the key holds every option of the solver built and a digest of the library's sources)."""
    fom = make_solver(problem, cfg.solver, out.solver_logger(f"{tag}/fom_ilqr/cost"),
                      max_iter=cfg.closed_loop.fom_max_iter)

    def compute():
        res = fom.solve(problem.x0, problem.zero_controls())
        entry = {"cost": float(res.cost), "iterations": int(res.iterations),
                 "converged": bool(res.converged), "wall_time_s": res.wall_time,
                 "status": res.statuses()[0].name.lower(), "cost_history": res.cost_history}
        return entry, res.X, res.U

    if not cfg.closed_loop.fom_cache:
        return compute()
    key = {"system": OmegaConf.to_container(cfg.system, resolve=True), "dtype": cfg.dtype,
           "linearization": cfg.solver.linearization, "solver": solver_options(fom),
           "library": library_fingerprint()}
    return cached(cfg.closed_loop.fom_cache_dir, "fom_ilqr", key, compute)


def _start(cfg: DictConfig, out_dir):
    dtype = setup(cfg)
    problem = build_problem(cfg.system, dtype)
    make_solver(problem, cfg.solver)  # a bad solver option fails now, not after the reductions
    return Outputs(cfg, out_dir), problem


def run_hsv(cfg: DictConfig, out_dir) -> dict:
    """Fig. 4.3 on its own."""
    out, problem = _start(cfg, out_dir)
    results = hankel_values(cfg, out, problem)
    out.finish(results, {"bt_sigma2_over_sigma1": float(results["bt"]["normalized"][1])})
    return results


def run_open_loop(cfg: DictConfig, out_dir) -> dict:
    """Figs. 4.4-4.6 on their own; results.json key "errors"."""
    out, problem = _start(cfg, out_dir)
    results = open_loop(cfg, out, problem)
    metrics = {f"{m}_error_r{r}": e for m, by in results["errors"].items() for r, e in by.items()
               if int(r) == cfg.open_loop.figure_order}
    out.finish(results, metrics)
    return results


def run_closed_loop(cfg: DictConfig, out_dir) -> dict:
    """Figs. 4.7-4.9 and the cost table; results.json keys "bt", "lqgbt", "fom_ilqr"."""
    out, problem = _start(cfg, out_dir)
    results = closed_loop(cfg, out, problem)
    metrics = {f"{m}_{k}": results[m][k] for m in ("bt", "lqgbt") if m in results
               for k in ("rom_cost", "fom_cost", "iterations")}
    if "fom_ilqr" in results:
        metrics["fom_ilqr_cost"] = results["fom_ilqr"]["cost"]
    out.finish(results, metrics)
    return results


def run_main(cfg: DictConfig, out_dir) -> dict:
    """The main job: every Burgers result of Sec. 4.3, the thesis-linearization ablation and
    the reproduction table (reproduction.md)."""
    start = time.perf_counter()
    out, problem = _start(cfg, out_dir)
    with out.phase("hsv"):
        results = {"hsv": hankel_values(cfg, out, problem)}
    with out.phase("open_loop"):
        results["open_loop"] = open_loop(cfg, out, problem)
    closed_cfg = OmegaConf.merge(cfg, {"rom": {"orders": []}})
    with out.phase("closed_loop"):
        results["closed_loop"] = closed_loop(closed_cfg, out, problem)
    ablation = OmegaConf.merge(closed_cfg, {"solver": {"linearization": "thesis"},
                                            "closed_loop": {"fom_baseline": False}})
    with out.phase("thesis_linearization"):
        results["thesis_linearization"] = closed_loop(ablation, out, problem,
                                                      tag="thesis_linearization")
    results["wall_time_s"] = time.perf_counter() - start
    log.info("phase times (s): %s", {k: round(v, 1) for k, v in out.phases.seconds.items()})
    table = reproduction_table(results)
    (out.dir / "reproduction.md").write_text(table)
    log.info("reproduction table (%s):\n%s", out.dir / "reproduction.md", table)
    cl = results["closed_loop"]
    out.finish(results, {"bt_fom_cost": cl["bt"]["fom_cost"],
                         "lqgbt_fom_cost": cl["lqgbt"]["fom_cost"],
                         "wall_time_s": results["wall_time_s"]})
    return results
