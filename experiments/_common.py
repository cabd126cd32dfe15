"""Glue shared by the Hydra apps: seeding, builders from config, results.json, TensorBoard.

Each app defines ``run(cfg, out_dir) -> dict`` (callable from tests) and calls
``main(config_name, run)``; the decorated entry point only resolves Hydra's output dir.
"""

from __future__ import annotations

import json
import logging
import math
import random
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

import torch_ilqr as ti
from torch_ilqr.config import register_configs
from torch_ilqr.logger import TensorBoardLogger, flatten_hparams, write_hparams

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
log = logging.getLogger("torch_ilqr.experiments")
register_configs()

DTYPES = {"float64": torch.float64, "float32": torch.float32}


def setup(cfg: DictConfig) -> torch.dtype:
    """Seed every RNG and fix dtype/threads at the start of a job (joblib reuses workers)."""
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)  # noqa: NPY002 - the global RNG other code may draw from
    random.seed(cfg.seed)
    if cfg.dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {cfg.dtype!r}")
    torch.set_default_dtype(DTYPES[cfg.dtype])
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    return DTYPES[cfg.dtype]


def build_problem(system_cfg: DictConfig, dtype: torch.dtype) -> ti.problems.Problem:
    """The Problem named by ``system.name`` with every other key as its argument."""
    kwargs = OmegaConf.to_container(system_cfg, resolve=True)
    name = kwargs.pop("name")
    factories = {"pendulum": ti.problems.pendulum, "two_link_arm": ti.problems.two_link_arm,
                 "burgers": ti.problems.burgers}
    if name not in factories:
        raise ValueError(f"system.name must be one of {sorted(factories)}, got {name!r}")
    return factories[name](dtype=dtype, **kwargs)


class ThesisLinearization(ti.DiscreteDynamics):
    """Ablation, not library: step as the wrapped dynamics, but linearize as
    A_k = I + dt f_x(x_k, u_k), B_k = f_u (= B): dt is left out of B_k, as the published
    Burgers numbers suggest the thesis did."""

    def __init__(self, inner: ti.dynamics.DiscretizedSystem):
        super().__init__(state_dim=inner.state_dim, control_dim=inner.control_dim)
        self.inner = inner

    def step(self, x, u):
        return self.inner.step(x, u)

    def step_jacobians(self, x, u, x_next=None):
        fx, fu = self.inner.system.jacobians(x, u)
        eye = torch.eye(self.state_dim, dtype=x.dtype, device=x.device)
        return eye + self.inner.dt * fx, fu

    def select(self, idx):
        return ThesisLinearization(self.inner.select(idx))


def dynamics_for(problem: ti.problems.Problem, solver_cfg: DictConfig) -> ti.DiscreteDynamics:
    if solver_cfg.linearization == "consistent":
        return problem.dynamics
    if solver_cfg.linearization == "thesis":
        return ThesisLinearization(problem.dynamics)
    raise ValueError(f"solver.linearization must be 'consistent' or 'thesis', got "
                     f"{solver_cfg.linearization!r}")


def make_solver(problem, solver_cfg: DictConfig, logger=None, **overrides) -> ti.ILQR:
    options = dict(tol=solver_cfg.tol, max_iter=solver_cfg.max_iter,
                   line_search=solver_cfg.line_search, regularization=solver_cfg.regularization,
                   progress=solver_cfg.progress and sys.stderr.isatty())
    options.update(overrides)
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


def timed(fn: Callable, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def to_jsonable(value):
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, torch.Tensor):
        return to_jsonable(value.detach().cpu().tolist())
    if isinstance(value, (np.ndarray, np.generic)):
        return to_jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def save_results(out_dir: Path, results: dict, name: str = "results.json") -> Path:
    path = Path(out_dir) / name
    path.write_text(json.dumps(to_jsonable(results), indent=2))
    return path


class Outputs:
    """One job's outputs: a TensorBoard writer (or none), figures, results."""

    def __init__(self, cfg: DictConfig, out_dir: Path):
        self.cfg = cfg
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.writer = None
        if cfg.logger.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(self.dir / "tb"))

    def solver_logger(self, prefix: str):
        if self.writer is None:
            return None
        return TensorBoardLogger(self.writer, prefix, per_member=self.cfg.logger.per_member)

    def figure(self, fig, name: str) -> None:
        """Save as ``name.png`` and log to TensorBoard under ``figures/name``."""
        if not self.cfg.logger.figures:
            return
        fig.savefig(self.dir / f"{name}.png", dpi=120)
        if self.writer is not None:
            self.writer.add_figure(f"figures/{name}", fig, close=False)
        import matplotlib.pyplot as plt

        plt.close(fig)

    def scalar(self, tag: str, value: float, step: int = 0) -> None:
        if self.writer is not None:
            self.writer.add_scalar(tag, float(value), step)

    def finish(self, results: dict, metrics: dict[str, float]) -> None:
        save_results(self.dir, results)
        if self.writer is not None:
            hp = flatten_hparams(OmegaConf.to_container(self.cfg, resolve=True))
            write_hparams(self.writer, hp, {f"hparam/{k}": float(v) for k, v in metrics.items()})
            self.writer.close()


def main(config_name: str, run: Callable[[DictConfig, Path], dict]) -> None:
    """Run ``run`` as a Hydra app; a failing job leaves results.json with its error."""
    import hydra
    from hydra.core.hydra_config import HydraConfig

    def _app(cfg: DictConfig) -> None:
        out_dir = Path(HydraConfig.get().runtime.output_dir)
        try:
            run(cfg, out_dir)
        except Exception as exc:
            save_results(out_dir, {"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                                   "traceback": traceback.format_exc()})
            raise

    # Hydra would name the job after this file; name it (and its dirs) after the app script
    if not any(a.startswith("hydra.job.name=") for a in sys.argv[1:]):
        sys.argv.append(f"hydra.job.name={Path(sys.argv[0]).stem}")
    hydra.main(version_base="1.3", config_path=str(CONF), config_name=config_name)(_app)()
