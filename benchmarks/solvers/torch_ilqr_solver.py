"""torch_ilqr on a benchmark problem: ``ti.ILQR(dyn, cost, tol, max_iter, line_search)``.

Dynamics: ``ti.discretize(system, dt, "euler")`` of ``InvertedPendulum`` or
``QuadraticSystem(A, G (n, n, n) dense, B)``, both with analytic Jacobians; cost
``QuadraticCost(Q, R, Qf)`` with the problem's matrices as they are (same convention).
Options: tol (relative cost change, default 1e-10), max_iter (1000), line_search,
device ("cpu"/"cuda"), memory_budget (bytes; chunked solves), time_parallel (multiple
shooting with associative scans, ``torch_ilqr_parallel``), backward ("auto": the compiled
backward pass on a CPU with numba; "torch": the batched torch sweep,
``torch_ilqr_torch_backward``).
"""

from __future__ import annotations

import numpy as np

from benchmarks.problems import Pendulum, Problem
from benchmarks.solvers import Outcome, Runner


def available() -> str | None:
    try:
        import torch_ilqr  # noqa: F401
    except ImportError as exc:
        return f"not installed ({exc})"
    return None


def build(problem: Problem, device: str = "cpu"):
    """(dynamics, cost) of torch_ilqr for ``problem``, float64 on ``device``."""
    import torch

    import torch_ilqr as ti

    def t(a):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64, device=device)

    model = problem.model
    if isinstance(model, Pendulum):
        system = ti.systems.InvertedPendulum(model.mass, model.length, model.gravity,
                                             model.friction)
    else:
        system = ti.systems.QuadraticSystem(t(model.A), t(model.G), t(model.B),
                                            device=device)
    dyn = ti.discretize(system, problem.dt, "euler").to(device)
    cost = ti.QuadraticCost(t(problem.Q), t(problem.R), t(problem.Qf)).to(device)
    return dyn, cost


class TorchILQR(Runner):
    def __init__(self, problem: Problem, x0: np.ndarray, *, line_search: bool, tol: float = 1e-10,
                 max_iter: int = 1000, device: str = "cpu", memory_budget: float | None = None,
                 time_parallel: bool = False, backward: str = "auto"):
        import torch

        import torch_ilqr as ti

        self.torch, self.ti, self.device = torch, ti, device
        self.dyn, self.cost = build(problem, device)
        self.x0 = torch.as_tensor(x0, dtype=torch.float64, device=device)
        self.U0 = torch.zeros(x0.shape[0], problem.horizon, problem.control_dim,
                              dtype=torch.float64, device=device)
        self.line_search, self.tol, self.max_iter = line_search, tol, max_iter
        self.memory_budget = memory_budget
        self.time_parallel = time_parallel
        self.backward = backward

    def settings(self) -> str:
        return (f"ILQR(tol={self.tol:g} rel. cost change, max_iter={self.max_iter}, "
                f"line_search={self.line_search}"
                + ("" if self.memory_budget is None
                   else f", memory_budget={self.memory_budget / 2**30:g} GiB")
                + (", time_parallel=True" if self.time_parallel else "")
                + ("" if self.backward == "auto" else f", backward={self.backward!r}")
                + f"), analytic Jacobians, {self.device}")

    def solve(self, max_iter: int | None = None) -> Outcome:
        torch = self.torch
        cuda = self.device.startswith("cuda")
        if cuda:
            torch.cuda.reset_peak_memory_stats()
        solver = self.ti.ILQR(self.dyn, self.cost, tol=self.tol,
                              max_iter=max_iter or self.max_iter, line_search=self.line_search,
                              memory_budget=self.memory_budget,
                              time_parallel=self.time_parallel, backward=self.backward)
        res = solver.solve(self.x0, self.U0)
        if cuda:
            torch.cuda.synchronize()
        extra = {"torch_peak_mib": torch.cuda.max_memory_allocated() / 2**20} if cuda else {}
        status = [s.name.lower() for s in res.statuses()]
        return Outcome(res.U.cpu().numpy(), res.iterations.cpu().numpy(), status,
                       res.cost.cpu().numpy(), extra)

    def own_zero_cost(self) -> np.ndarray:
        X = self.dyn.rollout(self.x0, self.U0)
        return self.cost.evaluate(X, self.U0).cpu().numpy()


def make(problem: Problem, x0: np.ndarray, options: dict) -> Runner:
    return TorchILQR(problem, x0, **options)
