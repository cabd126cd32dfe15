"""The ROM families of the comparison app as one zero-padded batch: BT, LQG-BT (the thesis),
POD, QB-BT, operator inference, and energy-preserving ("_ep") variants of the balanced ones.

Shapes: n FOM states, r order, m controls, N horizon, T training trajectories, K members.

* "bt", "lqgbt": ``ti.problems.balance`` (Petrov–Galerkin projection of A, G, B, C).
* "pod": snapshots of the FOM under the training inputs, ``ti.reduction.pod`` with E = M (the
  FE mass matrix), Galerkin projection (test basis M V): ``V_rᵀ M V_r = I``.
* "qbbt": ``ti.reduction.quadratic_balanced_truncation`` of (A, G, B, C) with input_scale γ.
* "opinf": A, G, B learned on the POD basis from the same snapshots and their exact
  backward-Euler derivatives; λ by ``select_regularization`` on a validation trajectory.
* "<kind>_ep": the ROM of <kind> with ``energy_preserving(G_r, S)``, S = diag(1 / σ_i) (σ the
  balancing's singular values, 1 for modes kept exactly): the reduced A_r of BT and QB-BT
  satisfies ``A_r Σ + Σ A_rᵀ ≤ 0``, so with S = Σ⁻¹ the unforced ROM energy xᵀSx cannot grow.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch
from omegaconf import DictConfig

import torch_ilqr as ti
from torch_ilqr.experiment.builders import projection, solve
from torch_ilqr.experiment.outputs import timed
from torch_ilqr.systems.quadratic import ReducedQuadraticSystem

BASE_METHODS = ("bt", "lqgbt", "pod", "qbbt", "opinf")
EP_METHODS = ("bt_ep", "lqgbt_ep", "qbbt_ep")
FAMILY_METHODS = BASE_METHODS + EP_METHODS
FAMILY_NAMES = {"bt": "BT", "lqgbt": "LQG-BT", "pod": "POD", "qbbt": "QB-BT",
                "opinf": "OpInf", "bt_ep": "BT+EP", "lqgbt_ep": "LQG-BT+EP",
                "qbbt_ep": "QB-BT+EP"}
TRAINING = ("zero", "sine", "random", "fom_optimal")


@dataclass
class TrainingData:
    """FOM trajectories X (T, N+1, n) under inputs U (T, N, m); a validation pair (X, U)."""

    X: torch.Tensor
    U: torch.Tensor
    X_val: torch.Tensor
    U_val: torch.Tensor
    seconds: float


def random_inputs(problem, amplitude: float, hold: int, generator) -> torch.Tensor:
    """(N, m) piecewise-constant inputs, N(0, amplitude²) held for ``hold`` steps."""
    N, m = problem.horizon, problem.dynamics.control_dim
    levels = torch.randn(math.ceil(N / hold), m, generator=generator, dtype=problem.x0.dtype)
    return amplitude * levels.repeat_interleave(hold, dim=0)[:N]


def training_inputs(cfg: DictConfig, problem, kind: str, generator) -> torch.Tensor:
    c = cfg.rom_comparison
    if kind == "zero":
        return problem.zero_controls()
    if kind == "sine":  # the thesis's test inputs: in-sample for the open-loop error
        from torch_ilqr.experiment.burgers import sine_inputs

        return sine_inputs(problem, cfg.open_loop.amplitude)
    if kind == "random":
        return random_inputs(problem, c.random_amplitude, c.random_hold, generator)
    if kind == "fom_optimal":  # iLQR on the FOM (closed_loop.fom_max_iter iterations)
        return solve(problem, cfg, max_iter=cfg.closed_loop.fom_max_iter).U.reshape(
            problem.horizon, -1)
    raise ValueError(f"rom_comparison.training entries must be in {TRAINING}, got {kind!r}")


def training_data(cfg: DictConfig, problem) -> TrainingData:
    """The FOM under every training input of cfg (one batched rollout) and a validation run
    under fresh random inputs (seed + 1)."""
    g = torch.Generator().manual_seed(int(cfg.seed))
    U = torch.stack([training_inputs(cfg, problem, k, g) for k in cfg.rom_comparison.training])
    g_val = torch.Generator().manual_seed(int(cfg.seed) + 1)
    U_val = random_inputs(problem, cfg.rom_comparison.random_amplitude,
                          cfg.rom_comparison.random_hold, g_val)
    U_all = torch.cat([U, U_val[None]])
    X_all, seconds = timed(problem.dynamics.rollout, problem.x0.expand(len(U_all), -1), U_all)
    return TrainingData(X_all[:-1], U, X_all[-1], U_val, seconds)


def _mass(system) -> np.ndarray:
    return system.M.detach().cpu().numpy()


def _projected(system, proj) -> ReducedQuadraticSystem:
    return system.project(proj)


# the kit's name of the library's S = diag(1/σ) (kept for callers of the kit)
energy_weight = ti.reduction.energy_weight


def _pod_projection(data: TrainingData, problem, order: int):
    return ti.reduction.pod_projection(data.X, order, E=_mass(problem.system))


def _opinf_roms(cfg, problem, data: TrainingData, proj, orders) -> tuple[list, dict, dict]:
    """One learned ROM per order on the POD basis; {order: chosen λ}; {order: why the fit
    cannot be trusted, or None} (``reduction.fit_diagnosis``)."""
    samples = ti.reduction.trajectory_samples(data.X, data.U, problem.dt)
    validation = (data.X_val.numpy(), data.U_val.numpy(), problem.dt)
    c = cfg.rom_comparison
    grid = [(float(a), float(b)) for a in c.opinf_grid for b in c.opinf_quadratic_grid]
    roms, lams, diagnoses = [], {}, {}
    for r in orders:
        p = proj.truncate(r)
        with warnings.catch_warnings():  # the diagnosis goes into the results instead
            warnings.simplefilter("ignore", ti.reduction.ReductionWarning)
            fit = ti.reduction.opinf_rom(samples, p.W, validation, grid=grid)
        lams[r] = fit.operators.regularization
        diagnoses[r] = fit.diagnosis
        roms.append(ti.problems.learned_rom(problem.system, fit.operators, p))
    return roms, lams, diagnoses


@dataclass
class FamilyBatch:
    """All (method, order) ROMs as one problem; per-method set-up seconds; OpInf λ's and
    their diagnoses ({order: reason the fit is untrusted, or None})."""

    problem: ti.problems.Problem
    members: list[tuple[str, int]]
    setup_s: dict[str, float]
    regularization: dict[int, float]
    training_s: float
    fit_diagnoses: dict[int, str | None] = field(default_factory=dict)

    def index(self, method: str, order: int) -> int:
        return self.members.index((method, int(order)))


def family_batch(cfg: DictConfig, problem, methods, orders) -> FamilyBatch:
    """Every (method, order) ROM of ``methods`` x ``orders`` stacked in one ROM problem.

    Set-up seconds: balancing (BT, LQG-BT, QB-BT) or POD / the regressions (OpInf); the
    shared FOM training rollouts are reported apart (``training_s``)."""
    unknown = sorted(set(methods) - set(FAMILY_METHODS))
    if unknown:
        raise ValueError(f"rom_comparison.methods must be in {FAMILY_METHODS}, got {unknown}")
    system, top = problem.system, max(orders)
    roms, members, seconds, lams, diagnoses = [], [], {}, {}, {}
    data = training_data(cfg, problem) if {"pod", "opinf"} & set(methods) else None
    pod, pod_s = (timed(_pod_projection, data, problem, top) if data is not None
                  else (None, 0.0))
    bases: dict = {}
    for method in methods:
        base = method.removesuffix("_ep")
        if method == "pod":
            seconds[method] = pod_s
            built = [_projected(system, pod.truncate(r)) for r in orders]
        elif method == "opinf":
            (built, lams, diagnoses), fit_s = timed(_opinf_roms, cfg, problem, data, pod,
                                                    orders)
            seconds[method] = pod_s + fit_s
        else:
            if base not in bases:
                bases[base] = _balanced(cfg, problem, base, top)
            proj, seconds[method] = bases[base]
            make = ti.problems.energy_preserving_rom if method.endswith("_ep") else _projected
            built = [make(system, proj.truncate(r)) for r in orders]
        roms += built
        members += [(method, r) for r in orders]
    rom = ti.problems.reduced_problem(problem, roms)
    return FamilyBatch(rom, members, seconds, lams, 0.0 if data is None else data.seconds,
                       diagnoses)


def _balanced(cfg, problem, method: str, order: int):
    if method in ("bt", "lqgbt"):
        return projection(problem, method, order)
    s = problem.system
    A, B, C = (t.detach().cpu().numpy() for t in (s.A, s.B, s.C))
    return timed(ti.reduction.quadratic_balanced_truncation, A, s.G, B, C, order,
                 input_scale=cfg.rom_comparison.qbbt_input_scale)
