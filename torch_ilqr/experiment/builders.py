"""From config to library objects: problems, solvers, ROM batches.

Shapes: n FOM states, r ROM order, m controls, N horizon, K members of a ROM batch.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass

import torch
from omegaconf import DictConfig, OmegaConf

import torch_ilqr as ti
from torch_ilqr.dynamics.thesis import ThesisLinearization
from torch_ilqr.experiment.outputs import timed
from torch_ilqr.experiment.progress import FanOut, IterationLines

log = logging.getLogger("torch_ilqr.experiments")

FACTORIES = {"pendulum": ti.problems.pendulum, "two_link_arm": ti.problems.two_link_arm,
             "burgers": ti.problems.burgers, "burgers2d": ti.problems_fem.burgers2d,
             "fisher2d": ti.problems_fem.fisher2d}
ROM_METHODS = ("bt", "lqgbt")
METHOD_NAMES = {"bt": "BT", "lqgbt": "LQG-BT"}


def build_problem(system_cfg: DictConfig, dtype: torch.dtype) -> ti.problems.Problem:
    """The Problem named by ``system.name`` with every other key as its argument."""
    kwargs = OmegaConf.to_container(system_cfg, resolve=True)
    name = kwargs.pop("name")
    if name not in FACTORIES:
        raise ConfigError(f"system.name must be one of {sorted(FACTORIES)}, got {name!r}")
    try:
        return FACTORIES[name](dtype=dtype, **kwargs)
    except (ValueError, TypeError) as exc:
        key = _named_key(str(exc), kwargs)
        if key is None:
            raise  # not a message about one of the config's values: keep the traceback
        raise ConfigError(f"system.{exc}") from exc


class ConfigError(ValueError):
    """A config value an app cannot use; the message starts with its key (``system.n ...``).
    ``run_job`` reports it in one line, without a traceback."""


def _named_key(message: str, kwargs: dict) -> str | None:
    """The config key a factory's error message starts with ("n must be ..."), if any."""
    head = message.split(" ", 1)[0].strip("`'\"")
    return head if head in kwargs else None


def dynamics_for(problem: ti.problems.Problem, solver_cfg: DictConfig) -> ti.DiscreteDynamics:
    """The problem's dynamics, or the thesis-linearization ablation (solver.linearization)."""
    if solver_cfg.linearization == "consistent":
        return problem.dynamics
    if solver_cfg.linearization == "thesis":
        return ThesisLinearization(problem.dynamics)
    raise ValueError(f"solver.linearization must be 'consistent' or 'thesis', got "
                     f"{solver_cfg.linearization!r}")


def make_solver(problem, solver_cfg: DictConfig, logger=None, **overrides) -> ti.ILQR:
    """``ti.ILQR`` from the solver group; ``overrides`` replace single options.

    With ``solver.progress``: a tqdm bar on a terminal, else an iteration line every 10 s.
    """
    tty = sys.stderr.isatty()
    options = dict(tol=solver_cfg.tol, max_iter=solver_cfg.max_iter,
                   line_search=solver_cfg.line_search, regularization=solver_cfg.regularization,
                   progress=solver_cfg.progress and tty,
                   time_parallel=bool(solver_cfg.get("time_parallel", False)))
    options.update(overrides)
    if solver_cfg.progress and not tty and overrides.get("progress", True):
        logger = FanOut(logger, IterationLines(getattr(logger, "prefix", "iLQR")))
    return ti.ILQR(dynamics_for(problem, solver_cfg), problem.cost, logger=logger, **options)


def solve(problem, cfg: DictConfig, logger=None, **overrides) -> ti.ILQRResult:
    """iLQR from zero controls, or multi-start when ``solver.num_starts > 0``."""
    solver = make_solver(problem, cfg.solver, logger, **overrides)
    U0 = problem.zero_controls()
    if cfg.solver.num_starts > 0:
        g = torch.Generator().manual_seed(cfg.seed)
        best, index, batch = ti.multistart(solver, problem.x0, U0, cfg.solver.num_starts,
                                           scale=cfg.solver.start_scale, generator=g)
        log.info("multi-start: best of %d is start %d (cost %.6g)", batch.cost.numel(), index,
                 float(best.cost))
        return best
    return solver.solve(problem.x0, U0)


def methods_of(cfg: DictConfig) -> list[str]:
    """rom.method as a list: "both" is ["bt", "lqgbt"]."""
    method = cfg.rom.method
    if method == "both":
        return list(ROM_METHODS)
    if method not in ROM_METHODS:
        raise ValueError(f"rom.method must be bt, lqgbt or both for this app, got {method!r}")
    return [method]


def projection(problem, method: str, order: int) -> tuple[ti.reduction.Projection, float]:
    """``ti.problems.balance(problem, method, order)`` and its seconds."""
    return timed(ti.problems.balance, problem, method, order)


@dataclass
class RomBatch:
    """ROMs of every (method, order) pair as one problem (member k = members[k]).

    problem: the ROM problem, a zero-padded batch (``StackedQuadraticSystem``) unless it was
    built from a single pair with ``stack=False``.  reduction_s: seconds per method.
    """

    problem: ti.problems.Problem
    members: list[tuple[str, int]]
    reduction_s: dict[str, float]

    def index(self, method: str, order: int) -> int:
        return self.members.index((method, int(order)))


def rom_batch(problem, methods, orders, *, stack: bool = True) -> RomBatch:
    """One balancing per method at max(orders), truncated to every order, reduced as one
    batch (one ROM when ``stack`` is False and there is a single pair)."""
    orders = [int(r) for r in orders]
    projs, members, seconds = [], [], {}
    for method in methods:
        proj, seconds[method] = projection(problem, method, max(orders))
        projs += [proj.truncate(r) for r in orders]
        members += [(method, r) for r in orders]
    single = not stack and len(projs) == 1
    rom = ti.problems.reduce(problem, projs[0] if single else projs)
    return RomBatch(rom, members, seconds)
