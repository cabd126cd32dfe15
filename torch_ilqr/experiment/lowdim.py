"""Sections 4.1-4.2: iLQR on a low-dimensional system, its figure and its numbers."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import build_problem, log, solve
from torch_ilqr.experiment.outputs import Outputs
from torch_ilqr.plotting import plot_trajectory


def run_low_dimensional(cfg: DictConfig, out_dir: Path, figure: str, title: str) -> dict:
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    problem = build_problem(cfg.system, dtype)
    res = solve(problem, cfg, logger=out.solver_logger("ilqr"))
    target = problem.cost.target
    weighted = problem.cost.Qf.diagonal() > 0  # the final-state terms the cost penalizes
    err = float((res.X[-1] - target)[weighted].norm())
    results = {
        "system": cfg.system.name,
        "cost": float(res.cost),
        "iterations": int(res.iterations),
        "converged": bool(res.converged),
        "status": res.statuses()[0].name.lower(),
        "final_state_error": err,
        "final_state": res.X[-1],
        "wall_time_s": res.wall_time,
        "cost_history": res.cost_history,
    }
    log.info("%s: J = %.6g after %d iterations (%s), |x_N - x*| = %.3g, %.3f s",
             cfg.system.name, results["cost"], results["iterations"], results["status"], err,
             res.wall_time)
    fig = plot_trajectory(problem.times, res.X, res.U, target=float(target[0]), title=title)
    out.figure(fig, figure)
    out.finish(results, {"cost": results["cost"], "iterations": results["iterations"],
                         "final_state_error": err})
    return results


def run_pendulum(cfg: DictConfig, out_dir: Path) -> dict:
    """Fig. 4.1: iLQR swings the inverted pendulum up."""
    return run_low_dimensional(cfg, out_dir, "fig4_1_pendulum",
                               "Inverted pendulum: angle x1 and torque u (Fig. 4.1)")


def run_two_link_arm(cfg: DictConfig, out_dir: Path) -> dict:
    """Fig. 4.2: iLQR moves the 2-link arm to its target."""
    return run_low_dimensional(cfg, out_dir, "fig4_2_two_link_arm",
                               "Two-link arm: shoulder angle x1 and torque u1 (Fig. 4.2)")
