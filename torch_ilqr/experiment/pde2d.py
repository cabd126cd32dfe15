"""The 2-D finite-element pipeline on ``problems_fem.burgers2d`` / ``fisher2d`` (docs/pde2d.md).

Phases: ``build`` (the sparse FOM), ``uncontrolled`` (its rollout under u = 0), then per method
of rom.method (``bt``, ``lqgbt``): ``<method>/balance`` (one balancing at max(rom.orders), with
the states of pde2d.x0_input as extra inputs), ``<method>/rom_ilqr`` (iLQR on the ROMs of every
order of rom.orders, one zero-padded batch, from zero controls) and ``<method>/deploy`` (the
ROM controls on the full nonlinear model: open loop, and the ROM's time-varying LQR gains
acting on restrict(x)); then ``figures``.

python experiments/pde2d.py system=fisher2d system.n_side=52
    results.json: model, n, horizon, dt, orders, methods, x0_input, uncontrolled_cost,
        state_norm_uncontrolled (N+1,), <method> -> {singular_values, x0_error (the relative
        ‖V Wᵀ E x0 − x0‖_M), by_order -> {r -> {rom_cost, rom_iterations, rom_status,
        open_loop, feedback (full-model costs), norm_open_loop, norm_feedback (N+1,
        ‖x(t)‖_M), final_norm_open_loop, final_norm_feedback}}}, phase_s, status
    fig_costs_by_order.png, fig_state_norm.png, fig_field.png (the field z(t) on the mesh:
    uncontrolled, open loop and feedback), tb/ (the same figures as TensorBoard images)
"""

from __future__ import annotations

import math

import numpy as np
import torch
from omegaconf import DictConfig
from torch import Tensor

import torch_ilqr as ti
from torch_ilqr import plotting
from torch_ilqr.control.rollout import AffinePolicy, simulate
from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import METHOD_NAMES, build_problem, log, methods_of, solve
from torch_ilqr.experiment.controllers import LABELS, controller_from, deploy, finite_or_inf
from torch_ilqr.experiment.outputs import Outputs

X0_INPUTS = ("none", "x0", "snapshots")
CONTROLLERS = ("open_loop", "feedback")


def energy_norm(problem, X: Tensor) -> Tensor:
    """‖x‖_M = (xᵀ E x)^½ over the last axis of X (..., n) (inf where x is not finite)."""
    E = problem.system.E
    flat = X.detach().reshape(-1, X.shape[-1]).double().cpu().numpy()
    with np.errstate(invalid="ignore", over="ignore"):
        sq = np.einsum("ij,ij->i", flat, np.asarray(E @ flat.T).T)
    out = torch.from_numpy(np.sqrt(np.abs(sq))).reshape(X.shape[:-1])
    return torch.where(torch.isfinite(out), out, torch.full_like(out, math.inf))


def balancing_states(cfg: DictConfig, problem, free: Tensor):
    """What ``balance``'s x0_input gets: False, True (x0) or snapshots (k, n) of the free
    trajectory ``free`` (N+1, n), evenly spaced from x0 to x_N."""
    kind = cfg.pde2d.x0_input
    if kind not in X0_INPUTS:
        raise ValueError(f"pde2d.x0_input must be one of {X0_INPUTS}, got {kind!r}")
    if kind == "none":
        return False
    if kind == "x0":
        return True
    count = int(cfg.pde2d.snapshots)
    if count < 1:
        raise ValueError(f"pde2d.snapshots must be >= 1, got {count}")
    steps = torch.linspace(0, free.shape[0] - 1, count).round().long().unique()
    states = free[steps]
    if not bool(torch.isfinite(states).all()):
        raise ValueError("the uncontrolled rollout blew up: its snapshots cannot be balanced")
    return states


def balance(cfg: DictConfig, problem, method: str, orders: list[int], states):
    """The balancing at max(orders) with the extra input states, truncated to each order."""
    options = {"num_eigs": int(cfg.pde2d.bt_num_eigs)} if method == "bt" and \
        problem.system.state_dim >= ti.reduction.LOW_RANK_MIN_STATES else {}
    proj = ti.problems.balance(problem, method, max(orders), x0_input=states,
                               x0_scale=float(cfg.pde2d.x0_scale), **options)
    return proj, [proj.truncate(r) for r in orders]


def _member(policy: AffinePolicy, k: int) -> AffinePolicy:
    def pick(T):
        return None if T is None else T[k:k + 1]
    return AffinePolicy(pick(policy.U), pick(policy.Z), pick(policy.K))


def deploy_members(problem, ctrl, members: int) -> dict[str, tuple[list[float], Tensor]]:
    """Open loop and feedback of every member on the FOM: controller -> (costs (K,), X (K,
    N+1, n)).  When the batch's Newton solve fails (a member's state ran away and made
    E − dt(A + J_H) singular), the members are rolled out one by one and a failing one gets
    cost inf and a NaN trajectory."""
    try:
        return {name: (finite_or_inf(roll.cost), roll.X)
                for name, roll in deploy(problem, ctrl).items()}
    except ValueError as exc:
        log.warning("batched rollout on the full model failed (%s); one member at a time", exc)
    out = {}
    for name in CONTROLLERS:
        policy = getattr(ctrl, name)
        costs, X = [], []
        for k in range(members):
            observe = None if name == "open_loop" else (lambda x, k=k: ctrl.restrict(x)[k])
            try:
                roll = simulate(problem.dynamics, problem.x0, _member(policy, k),
                                observe=observe, cost=problem.cost)
                costs.append(finite_or_inf(roll.cost)[0])
                X.append(roll.X[0])
            except ValueError as exc:
                log.warning("%s, member %d: the full model's step failed (%s): cost inf",
                            name, k, exc)
                costs.append(math.inf)
                X.append(torch.full_like(X[0] if X else problem.x0.expand(
                    problem.horizon + 1, -1), math.nan))
        out[name] = (costs, torch.stack(X))
    return out


def x0_error(problem, proj) -> float:
    """‖V Wᵀ E x0 − x0‖_M / ‖x0‖_M: how much of x0 the ROM of ``proj`` keeps."""
    rom = problem.system.project(proj)
    lifted = rom.restrict(problem.x0) @ rom.V.mT
    return float(energy_norm(problem, lifted - problem.x0) / energy_norm(problem, problem.x0))


def method_entry(cfg: DictConfig, out: Outputs, problem, method: str, orders: list[int],
                 states) -> tuple[dict, dict]:
    """Balance, solve the ROM batch and deploy its controls on the FOM: (entry, rollouts)."""
    with out.phase(f"{method}/balance"):
        proj, projs = balance(cfg, problem, method, orders, states)
        rom = ti.problems.reduce(problem, projs if len(projs) > 1 else projs[0])
    with out.phase(f"{method}/rom_ilqr"):
        res = solve(rom, cfg, logger=out.solver_logger(f"{method}/rom_cost"))
        ctrl = controller_from(cfg, problem, rom, res)
    with out.phase(f"{method}/deploy"):
        rolls = deploy_members(problem, ctrl, len(orders))
    entry = {"singular_values": [float(s) for s in proj.singular_values[:max(orders) + 4]],
             "num_exact": int(proj.num_exact), "x0_error": x0_error(problem, projs[-1]),
             "by_order": {}}
    costs = {name: c for name, (c, _) in rolls.items()}
    norms = {name: energy_norm(problem, X) for name, (_, X) in rolls.items()}
    iterations = res.iterations.reshape(-1)
    statuses = res.statuses()
    for k, r in enumerate(orders):
        planned = int(iterations[k]) > 0  # 0: the ROM's own zero-control rollout blew up
        row = {"rom_cost": finite_or_inf(res.cost)[k], "rom_iterations": int(iterations[k]),
               "rom_status": statuses[k].name.lower()}
        for name in CONTROLLERS:
            row[name] = costs[name][k] if planned else math.inf
            row[f"norm_{name}"] = norms[name][k].tolist()
            row[f"final_norm_{name}"] = float(norms[name][k, -1])
            out.scalar(f"deploy/{method}/{name}", row[name], r)
        entry["by_order"][str(r)] = row
        log.info("%s r=%d: ROM cost %.4g (%d it, %s); full model: open loop %.4g, feedback "
                 "%.4g", method, r, row["rom_cost"], row["rom_iterations"], row["rom_status"],
                 row["open_loop"], row["feedback"])
    return entry, {name: X for name, (_, X) in rolls.items()}


def field_figure(problem, times: list[float], rows: dict[str, Tensor], title: str):
    """The field z(x, y, t) on the mesh (tripcolor of the nodal values, 0 on the walls): one
    row per trajectory of ``rows`` (label -> X (N+1, n)), one column per time, a shared scale."""
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    fem = problem.fem
    tri = Triangulation(fem.mesh.p[0], fem.mesh.p[1], fem.mesh.t.T)
    steps = [min(problem.horizon, max(0, round(t / problem.dt))) for t in times]
    values = {}
    for label, X in rows.items():
        for k in steps:
            full = np.zeros(fem.n_all)
            full[fem.interior] = X[k].detach().double().cpu().numpy()
            values[label, k] = full
    finite = [v for v in values.values() if np.isfinite(v).all()]
    lim = max((float(np.abs(v).max()) for v in finite), default=1.0) or 1.0
    fig, axes = plt.subplots(len(rows), len(steps), figsize=(3 * len(steps), 2.8 * len(rows)),
                             squeeze=False, constrained_layout=True)
    image = None
    for i, label in enumerate(rows):
        for j, k in enumerate(steps):
            ax = axes[i, j]
            v = values[label, k]
            if np.isfinite(v).all():
                image = ax.tripcolor(tri, v, shading="gouraud", cmap="RdBu_r", vmin=-lim,
                                     vmax=lim)
            else:
                ax.text(0.5, 0.5, "blew up", ha="center", va="center")
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{label}, t = {k * problem.dt:.2f}", fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.8)
    fig.suptitle(title)
    return fig


def figures(cfg: DictConfig, out: Outputs, problem, results: dict, free: Tensor,
            controlled: dict) -> None:
    methods, orders = results["methods"], results["orders"]
    series = {f"{METHOD_NAMES[m]} {LABELS[n]}": {int(r): row[n] for r, row in
                                                 results[m]["by_order"].items()}
              for m in methods for n in CONTROLLERS}
    out.figure(plotting.plot_series(series, {"uncontrolled": results["uncontrolled_cost"]},
                                    xlabel="ROM order r", ylabel="full-model cost J(x, u)",
                                    title=f"{results['model']}, n = {results['n']}",
                                    infinite="blew up"), "fig_costs_by_order")
    order = int(cfg.pde2d.field_order) or max(orders)
    if order not in orders:
        raise ValueError(f"pde2d.field_order must be 0 or one of rom.orders {orders}, got "
                         f"{order}")
    k = orders.index(order)
    norms = {"uncontrolled": results["state_norm_uncontrolled"]}
    for m in methods:
        row = results[m]["by_order"][str(order)]
        for n in CONTROLLERS:
            norms[f"{METHOD_NAMES[m]} {LABELS[n]}"] = row[f"norm_{n}"]
    out.figure(plotting.plot_norms(problem.times, norms, ylabel="‖x(t)‖_M",
                                   title=f"{results['model']}: state norm, r = {order}"),
               "fig_state_norm")
    m = methods[0]
    rows = {"uncontrolled": free, f"{METHOD_NAMES[m]} open loop": controlled[m]["open_loop"][k],
            f"{METHOD_NAMES[m]} feedback": controlled[m]["feedback"][k]}
    out.figure(field_figure(problem, list(cfg.pde2d.field_times), rows,
                            f"{results['model']}: z(x, y, t), r = {order}"), "fig_field")


def metrics_of(results: dict) -> dict[str, float]:
    """The finite full-model costs, for TensorBoard's hparams."""
    metrics = {"uncontrolled_cost": results["uncontrolled_cost"]}
    for m in results["methods"]:
        for r, row in results[m]["by_order"].items():
            for n in CONTROLLERS:
                metrics[f"{m}_r{r}_{n}"] = row[n]
    return {k: v for k, v in metrics.items() if math.isfinite(v)}


def run(cfg: DictConfig, out_dir) -> dict:
    """The whole pipeline for system=burgers2d|fisher2d; writes results.json (see above)."""
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    methods = methods_of(cfg)
    orders = sorted({int(r) for r in cfg.rom.orders} or {int(cfg.rom.order)})
    with out.phase("build"):
        problem = build_problem(cfg.system, dtype)
    n = problem.system.state_dim
    log.info("%s: n = %d states, m = %d, N = %d, dt = %g", cfg.system.name, n,
             problem.system.control_dim, problem.horizon, problem.dt)
    results: dict = {"model": cfg.system.name, "n": n, "horizon": problem.horizon,
                     "dt": problem.dt, "orders": orders, "methods": methods,
                     "x0_input": cfg.pde2d.x0_input}
    with out.phase("uncontrolled"):
        roll = simulate(problem.dynamics, problem.x0, AffinePolicy(problem.zero_controls()),
                        cost=problem.cost)
    free = roll.X[0]
    results["uncontrolled_cost"] = finite_or_inf(roll.cost)[0]
    results["state_norm_uncontrolled"] = energy_norm(problem, free).tolist()
    log.info("uncontrolled: cost %.4g, ‖x(T)‖_M %.4g", results["uncontrolled_cost"],
             results["state_norm_uncontrolled"][-1])
    states = balancing_states(cfg, problem, free)
    controlled = {}
    for method in methods:
        results[method], controlled[method] = method_entry(cfg, out, problem, method, orders,
                                                           states)
    with out.phase("figures"):
        figures(cfg, out, problem, results, free, controlled)
    out.finish(results, metrics_of(results))
    return results
