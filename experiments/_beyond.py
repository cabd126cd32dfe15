"""Glue for the beyond-the-thesis apps: a ROM controller deployed on the full Burgers model
(open loop as in the thesis, ROM-gain feedback, MPC), disturbance batches, a FOM with its own
viscosity per member, grids of another step, and the figures these apps add.

Shapes: n FOM states, r ROM order, m controls, N horizon, B batch (seeds or ROM orders).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from _burgers import methods_of, projection
from _common import Outputs, build_problem, log, make_solver, setup, solve, timed
from _report import METHOD_NAMES
from omegaconf import DictConfig
from torch import Tensor

import torch_ilqr as ti
from torch_ilqr import plotting
from torch_ilqr.mpc import MPC, MPCResult
from torch_ilqr.rollout import AffinePolicy, Rollout, simulate
from torch_ilqr.systems import ControlSystem

CONTROLLERS = ("open_loop", "feedback", "mpc")
LABELS = {"open_loop": "open loop (thesis)", "feedback": "ROM-gain feedback", "mpc": "MPC"}
NAMES = METHOD_NAMES


def start(cfg: DictConfig, out_dir) -> tuple[Outputs, ti.problems.Problem, list[str]]:
    """A Burgers app's prologue: seeded setup, its outputs, the FOM problem, the ROM methods."""
    dtype = setup(cfg)
    return Outputs(cfg, out_dir), build_problem(cfg.system, dtype), methods_of(cfg)


def finite_or_inf(values: Tensor) -> list[float]:
    """Costs as floats, inf for every non-finite entry (a blown-up ROM or plant)."""
    v = values.detach().reshape(-1)
    return [float(x) if math.isfinite(float(x)) else math.inf for x in v]


# -- the controller ---------------------------------------------------------------------------
RESTRICTIONS = ("galerkin", "least_squares")


def restriction(rom, Q: Tensor, kind: str):
    """x (B, n) -> ROM coordinates (B, r): "galerkin" Wᵀx (the Petrov-Galerkin restriction),
    or "least_squares" (VᵀQV)⁺VᵀQx, the ROM state whose lift V z is Q-closest to x (the
    pseudo-inverse leaves a zero-padded member's padding at 0)."""
    if kind == "galerkin":
        return rom.system.restrict
    if kind != "least_squares":
        raise ValueError(f"feedback.restriction must be one of {RESTRICTIONS}, got {kind!r}")
    V = rom.system.V  # (n, r) or (K, n, r)
    P = torch.linalg.pinv(V.mT @ Q @ V) @ V.mT @ Q  # (r, n) or (K, r, n)
    if P.ndim == 2:
        return lambda x: x @ P.mT
    return lambda x: (P @ x.expand(P.shape[0], -1).unsqueeze(-1)).squeeze(-1)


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
    proj, red_time = projection(problem, method, max(orders))
    projs = [proj.truncate(r) for r in orders]
    return ti.problems.reduce(problem, projs if len(orders) > 1 else projs[0]), red_time


def controller_from(cfg: DictConfig, problem, rom, res: ti.ILQRResult,
                    reduction_s: float = 0.0) -> RomController:
    """The policies of a ROM solution: its controls, and LQR gains at (res.X, res.U)."""
    feedback, gains_s = timed(AffinePolicy.from_trajectory, rom.dynamics, rom.cost, res.X, res.U)
    restrict = restriction(rom, problem.cost.Q, cfg.feedback.restriction)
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


# -- disturbances -----------------------------------------------------------------------------
def smooth_fields(nodes: Tensor, count: int, scale: float, modes: int,
                  generator: torch.Generator) -> Tensor:
    """(count, n) periodic fields Σ_{k<=modes} a_k sin(2πkξ) + b_k cos(2πkξ) on ``nodes``,
    a_k, b_k ~ N(0, scale² / modes): RMS ≈ scale."""
    k = torch.arange(1, modes + 1, dtype=nodes.dtype)[:, None]
    coef = torch.randn(count, 2, modes, 1, generator=generator, dtype=nodes.dtype)
    coef = coef * (scale / math.sqrt(modes))
    phase = 2 * math.pi * k * nodes
    return (coef[:, 0] * torch.sin(phase) + coef[:, 1] * torch.cos(phase)).sum(1)


class ViscosityBatch(ControlSystem):
    """The Burgers FOM with viscosity factor·ε per member: xdot = f_b A x + G(x ⊗ x) + B u
    (A = −ε M⁻¹K is linear in ε).  factors (B,); x (B, ..., n), u (B, ..., m)."""

    analytic_jacobians = True

    def __init__(self, fom: ti.systems.QuadraticSystem, factors: Tensor):
        super().__init__(fom.state_dim, fom.control_dim)
        if factors.ndim != 1 or not bool((factors > 0).all()):
            raise ValueError(f"factors must be a (B,) tensor of positive numbers, got "
                             f"{tuple(factors.shape)}")
        self.fom = fom
        self.register_buffer("factors", factors.to(fom.A.dtype))
        self.batch_size = factors.shape[0]

    def _factor(self, x: Tensor) -> Tensor:
        return self.factors.reshape(-1, *([1] * (x.ndim - 1)))

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        f = self.fom
        return self._factor(x) * (x @ f.A.mT) + f.G(x) + u @ f.B.mT

    def jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        f = self.fom
        fx = self._factor(x).unsqueeze(-1) * f.A + f.G.jacobian(x)
        return fx, f.B.expand(*u.shape[:-1], *f.B.shape)

    def select(self, idx: Tensor) -> ViscosityBatch:
        return ViscosityBatch(self.fom, self.factors.index_select(0, idx))


# -- other grids ------------------------------------------------------------------------------
def regrid(problem, N: int):
    """The same problem over the same T on N steps: dt = T / N, and the Riemann-sum cost
    Σ_k x_kᵀQx_k + u_kᵀRu_k kept comparable by scaling Q and R by horizon / N (Q_f as is)."""
    s = problem.horizon / N
    c = problem.cost
    cost = ti.QuadraticCost(s * c.Q, s * c.R, c.Qf, target=c.target,
                            running_target=c.running_target)
    dt = problem.horizon * problem.dt / N
    dynamics = ti.discretize(problem.system, dt, getattr(problem.dynamics, "method", "rk4"))
    return ti.problems.Problem(problem.system, dynamics, cost, problem.x0, N, dt)


# -- figures and tables -----------------------------------------------------------------------
def plot_series(series: dict[str, dict[int, float]], references: dict[str, float] | None = None,
                *, xlabel: str, ylabel: str, title: str, infinite: str = "ROM blew up"):
    """Log-scale lines against an integer x (an x on the top edge: inf, legend ``infinite``),
    dashed references."""
    fig = plotting.plot_errors_by_order(series, title=title)
    ax = fig.axes[0]
    for line in ax.lines:
        line.set_label(line.get_label().replace(": ROM blew up", f": {infinite}"))
    for i, (name, value) in enumerate((references or {}).items()):
        ax.axhline(value, color=f"C{len(series) + i}", ls="--", lw=1, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    return fig


def plot_distributions(data: dict[str, dict[str, list[float]]], *, title: str):
    """Box plots of cost samples: one panel per scenario, one box per controller."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(data), figsize=(4.0 * len(data), 3.6), squeeze=False,
                             layout="constrained")
    for ax, (scenario, by_ctrl) in zip(axes[0], data.items(), strict=True):
        names = list(by_ctrl)
        vals = [[v for v in by_ctrl[k] if math.isfinite(v)] for k in names]
        ax.boxplot(vals, showmeans=True)
        ax.set_xticks(range(1, len(names) + 1), [n.replace(" ", "\n") for n in names],
                      fontsize=7)
        blown = {k: sum(not math.isfinite(v) for v in by_ctrl[k]) for k in names}
        ax.set_title(scenario + "".join(f"\n{k}: {c} non-finite" for k, c in blown.items() if c),
                     fontsize=9)
        ax.set_ylabel("FOM cost")
    fig.suptitle(title)
    return fig


def fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "∞ (blew up)"
    return str(v)


def gap(value: float, best: float | None) -> str:
    """value relative to the FOM-iLQR cost, as '+x.x %'."""
    if best is None or not math.isfinite(value):
        return "–"
    return f"{100.0 * (value / best - 1.0):+.1f} %"
