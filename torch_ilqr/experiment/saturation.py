"""Saturated actuators: the pendulum swing-up under a torque limit, and the Burgers
ROM controller with |u_k| <= u_max swept over u_max, scored on the full model."""

from __future__ import annotations

import math
from pathlib import Path

import torch
from omegaconf import DictConfig

import torch_ilqr as ti
from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import build_problem, log, make_solver, projection
from torch_ilqr.experiment.outputs import Outputs


def swings(X: torch.Tensor) -> int:
    """Reversals of the angular velocity x2 along X (N+1, 2): half-swings of a pump-up."""
    w = X[:, 1]
    return int(((w[1:] * w[:-1]) < 0).sum())


def run_pendulum(cfg: DictConfig, out_dir: Path) -> dict:
    """Swing-up with |u| <= saturation.u_max against the unbounded swing-up."""
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    problem = build_problem(cfg.system, dtype)
    u_max = float(cfg.saturation.u_max)
    free = make_solver(problem, cfg.solver, out.solver_logger("unbounded")).solve(
        problem.x0, problem.zero_controls())
    bounded = make_solver(problem, cfg.solver, out.solver_logger("bounded"), u_lower=-u_max,
                          u_upper=u_max).solve(problem.x0, problem.zero_controls())
    results = {"u_max": u_max, "horizon": problem.horizon, "dt": problem.dt}
    for name, res in (("unbounded", free), ("bounded", bounded)):
        results[name] = {"cost": float(res.cost), "iterations": int(res.iterations),
                         "status": res.statuses()[0].name.lower(),
                         "max_abs_u": float(res.U.abs().max()), "swings": swings(res.X),
                         "final_state": res.X[-1], "wall_time_s": res.wall_time}
        log.info("%s: J = %.6g, %d iterations (%s), max|u| = %.3g, %d velocity reversals",
                 name, float(res.cost), int(res.iterations), results[name]["status"],
                 results[name]["max_abs_u"], results[name]["swings"])
    out.figure(_pendulum_figure(problem.times, free, bounded, u_max), "pendulum_torque_limit")
    out.finish(results, {"bounded_cost": results["bounded"]["cost"],
                         "bounded_swings": results["bounded"]["swings"]})
    return results


def _pendulum_figure(t, free, bounded, u_max):
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for res, name in ((free, "unbounded"), (bounded, f"|u| <= {u_max:g}")):
        ax1.plot(t, res.X[:, 0], label=name)
        ax2.step(t[:-1], res.U[:, 0], where="post", label=name)
    ax1.axhline(0.0, color="k", ls=":", lw=1)
    ax1.set_ylabel("angle x1 (0 = upright)")
    ax2.axhline(u_max, color="k", ls="--", lw=1)
    ax2.axhline(-u_max, color="k", ls="--", lw=1)
    ax2.set_ylabel("torque u")
    ax2.set_xlabel("t")
    ax1.legend()
    ax1.set_title("Pendulum swing-up under a torque limit")
    fig.tight_layout()
    return fig


def run_burgers(cfg: DictConfig, out_dir: Path) -> dict:
    """The BT ROM controller with |u| <= u_max, u_max = fraction · max|u| of the unbounded ROM
    control, all fractions one batch (per-member bounds); each control applied to the FOM."""
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    fom = build_problem(cfg.system, dtype)
    proj, reduction_s = projection(fom, "bt", cfg.rom.order)
    rom = ti.problems.reduce(fom, proj)
    free = make_solver(rom, cfg.solver, out.solver_logger("unbounded")).solve(
        rom.x0, rom.zero_controls())
    peak = float(free.U.abs().max())
    fractions = [float(f) for f in cfg.saturation.fractions]
    u_max = torch.tensor([f * peak for f in fractions], dtype=dtype)
    K = len(fractions)
    bounds = u_max[:, None, None]
    batch = make_solver(rom, cfg.solver, out.solver_logger("bounded"), u_lower=-bounds,
                        u_upper=bounds).solve(rom.x0.expand(K, -1),
                                              rom.zero_controls().expand(K, -1, -1))
    U = torch.cat([free.U.unsqueeze(0), batch.U])
    X = fom.dynamics.rollout(fom.x0.expand(K + 1, -1), U)
    J_fom = fom.cost.evaluate(X, U)
    rows = [{"u_max": math.inf, "fraction": math.inf, "rom_cost": float(free.cost),
             "fom_cost": float(J_fom[0]), "iterations": int(free.iterations),
             "status": free.statuses()[0].name.lower(), "max_abs_u": peak}]
    for k in range(K):
        rows.append({"u_max": float(u_max[k]), "fraction": fractions[k],
                     "rom_cost": float(batch.cost[k]), "fom_cost": float(J_fom[k + 1]),
                     "iterations": int(batch.iterations[k]),
                     "status": batch.statuses()[k].name.lower(),
                     "max_abs_u": float(batch.U[k].abs().max())})
    for i, row in enumerate(rows):
        out.scalar("saturation/fom_cost", row["fom_cost"], i)
        log.info("u_max %.4g: ROM J %.6g, FOM J %.6g (%s, %d iterations)", row["u_max"],
                 row["rom_cost"], row["fom_cost"], row["status"], row["iterations"])
    results = {"order": int(cfg.rom.order), "reduction_s": reduction_s, "sweep": rows,
               "zero_control_fom_cost": float(fom.cost.evaluate(
                   fom.dynamics.rollout(fom.x0, fom.zero_controls()), fom.zero_controls()))}
    out.figure(_burgers_figure(rom.times, rows, U), "burgers_saturation")
    out.finish(results, {"fom_cost_unbounded": rows[0]["fom_cost"],
                         "fom_cost_tightest": rows[-1]["fom_cost"]})
    return results


def _burgers_figure(t, rows, U):
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    finite = rows[1:]
    ax1.plot([r["u_max"] for r in finite], [r["fom_cost"] for r in finite], "o-",
             label="bounded ROM control")
    ax1.axhline(rows[0]["fom_cost"], color="k", ls="--", label="unbounded")
    ax1.set_xscale("log")
    ax1.set_xlabel("u_max")
    ax1.set_ylabel("FOM cost J")
    ax1.legend()
    for k, r in enumerate(rows):
        label = "unbounded" if k == 0 else f"u_max={r['u_max']:.3g}"
        ax2.step(t[:-1], U[k, :, 0], where="post", label=label)
    ax2.set_xlabel("t")
    ax2.set_ylabel("u_1")
    ax2.legend(fontsize=7)
    fig.suptitle("Burgers: BT ROM control under actuator saturation, scored on the FOM")
    fig.tight_layout()
    return fig
