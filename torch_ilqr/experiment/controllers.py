"""A ROM controller deployed on the full Burgers model: open loop as in the thesis, ROM-gain
feedback and MPC, and iLQR on the FOM as the reference.

Shapes: n FOM states, r ROM order, m controls, N horizon, B batch (seeds or ROM orders).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from omegaconf import DictConfig
from torch import Tensor

import torch_ilqr as ti
from torch_ilqr.control.mpc import MPC, MPCResult
from torch_ilqr.control.rollout import AffinePolicy, Rollout, simulate
from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import (
    build_problem,
    log,
    make_solver,
    methods_of,
    rom_batch,
    solve,
)
from torch_ilqr.experiment.outputs import Outputs, timed

CONTROLLERS = ("open_loop", "feedback", "mpc")
LABELS = {"open_loop": "open loop (thesis)", "feedback": "ROM-gain feedback", "mpc": "MPC"}


def start(cfg: DictConfig, out_dir) -> tuple[Outputs, ti.problems.Problem, list[str]]:
    """A Burgers app's prologue: seeded setup, its outputs, the FOM problem, the ROM methods."""
    dtype = setup(cfg)
    return Outputs(cfg, out_dir), build_problem(cfg.system, dtype), methods_of(cfg)


def finite_or_inf(values: Tensor) -> list[float]:
    """Costs as floats, inf for every non-finite entry (a blown-up ROM or plant)."""
    v = values.detach().reshape(-1)
    return [float(x) if math.isfinite(float(x)) else math.inf for x in v]


# -- the controller ---------------------------------------------------------------------------
@dataclass
class RomController:
    """iLQR on a ROM (or a zero-padded batch of ROMs) and the two policies it yields.

    result: the ROM solve (unbatched for one ROM, (K, ...) for K orders).  feedback: the
    time-varying LQR gains of one backward pass at the solution, acting on restrict(x)
    (Wᵀx unless feedback.restriction says otherwise).
    """

    rom: ti.problems.Problem
    result: ti.ILQRResult
    open_loop: AffinePolicy
    feedback: AffinePolicy
    restrict: Callable[[Tensor], Tensor]
    reduction_s: float
    gains_s: float


def rom_problem(problem, method: str, orders: list[int]) -> tuple[ti.problems.Problem, float]:
    """The BT or LQG-BT ROM of ``orders`` (a zero-padded batch when several) and the
    reduction's seconds."""
    batch = rom_batch(problem, [method], orders, stack=len(orders) > 1)
    return batch.problem, batch.reduction_s[method]


def controller_from(cfg: DictConfig, problem, rom, res: ti.ILQRResult,
                    reduction_s: float = 0.0) -> RomController:
    """The policies of a ROM solution: its controls, and LQR gains at (res.X, res.U)."""
    feedback, gains_s = timed(AffinePolicy.from_trajectory, rom.dynamics, rom.cost, res.X, res.U)
    restrict = ti.problems.restriction(rom, problem.cost.Q, cfg.feedback.restriction)
    return RomController(rom, res, AffinePolicy(res.U), feedback, restrict, reduction_s,
                         gains_s)


def rom_controller(cfg: DictConfig, problem, method: str, orders: list[int], logger=None,
                   **solver_overrides) -> RomController:
    """ROM(s) of ``orders`` solved from zero controls with cfg.solver, and their policies."""
    rom, red_time = rom_problem(problem, method, orders)
    res = solve(rom, cfg, logger=logger, **solver_overrides)
    return controller_from(cfg, problem, rom, res, red_time)


def deploy(problem, ctrl: RomController, *, plant=None, x0=None, noise=None
           ) -> dict[str, Rollout]:
    """Open loop and feedback on the plant (default: the FOM), batched over x0 / noise."""
    plant = problem.dynamics if plant is None else plant
    x0 = problem.x0 if x0 is None else x0
    cost = problem.cost
    return {"open_loop": simulate(plant, x0, ctrl.open_loop, noise=noise, cost=cost),
            "feedback": simulate(plant, x0, ctrl.feedback, observe=ctrl.restrict, noise=noise,
                                 cost=cost)}


def run_mpc(cfg: DictConfig, problem, ctrl: RomController, *, plant=None, x0=None,
            noise=None) -> MPCResult:
    """Receding-horizon iLQR on the ROM from restrict(x) every cfg.mpc.interval steps, warm-
    started from the ROM solution (the plan made before the task starts); every solve, the
    first included, does at most cfg.mpc.resolve_max_iter iterations (None: cfg.solver's)."""
    cap = cfg.mpc.resolve_max_iter or cfg.solver.max_iter
    solver = make_solver(ctrl.rom, cfg.solver, progress=False, max_iter=cap)
    mpc = MPC(solver, cfg.mpc.interval, horizon=cfg.mpc.horizon, observe=ctrl.restrict,
              feedback=cfg.mpc.feedback, pad=cfg.mpc.pad)
    return mpc.run(problem.dynamics if plant is None else plant,
                   problem.x0 if x0 is None else x0, ctrl.result.U, noise=noise,
                   cost=problem.cost)


def mpc_timing(out: MPCResult, dt: float, interval: int) -> dict:
    """Seconds per re-solve (after the first, which starts from the offline plan) against the
    real-time budget interval · dt."""
    t = out.solve_times[1:] if out.solve_times.numel() > 1 else out.solve_times
    return {"resolves": int(out.solve_times.numel()), "mean_resolve_s": float(t.mean()),
            "max_resolve_s": float(t.max()), "total_s": float(out.solve_times.sum()),
            "budget_s": interval * dt, "mean_iterations": float(out.iterations.double().mean())}


def fom_ilqr(cfg: DictConfig, problem, logger=None) -> tuple[dict, ti.ILQRResult]:
    """iLQR on the FOM itself from zero controls: the best this approach can do."""
    solver = make_solver(problem, cfg.solver, logger, max_iter=cfg.closed_loop.fom_max_iter)
    res = solver.solve(problem.x0, problem.zero_controls())
    log.info("FOM iLQR: cost %.4g, %d iterations (%s), %.1f s", float(res.cost),
             int(res.iterations), res.statuses()[0].name.lower(), res.wall_time)
    return {"cost": float(res.cost), "iterations": int(res.iterations),
            "status": res.statuses()[0].name.lower(), "wall_time_s": res.wall_time}, res
