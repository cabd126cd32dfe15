"""Solver adapters: each builds its own model of a ``benchmarks.problems.Problem`` and solves a
batch from zero controls.

Every adapter module defines ``available() -> str | None`` (None, or why it cannot run here)
and ``make(problem, x0, options) -> Runner``.  Building happens outside the timed region; the
timed region is ``Runner.solve(max_iter)`` alone.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

import numpy as np

# solver name -> (adapter module, fixed options)
SOLVERS: dict[str, tuple[str, dict]] = {
    "torch_ilqr": ("benchmarks.solvers.torch_ilqr_solver", {"line_search": True}),
    "torch_ilqr_thesis": ("benchmarks.solvers.torch_ilqr_solver", {"line_search": False}),
    "torch_ilqr_parallel": ("benchmarks.solvers.torch_ilqr_solver",
                            {"line_search": True, "time_parallel": True}),
    "torch_ilqr_torch_backward": ("benchmarks.solvers.torch_ilqr_solver",
                                  {"line_search": True, "backward": "torch"}),
    "mpc.pytorch": ("benchmarks.solvers.mpc_solver", {}),
    "crocoddyl": ("benchmarks.solvers.crocoddyl_solver", {}),
}


@dataclass
class Outcome:
    """What one solve returns. B members, N steps, m controls."""

    U: np.ndarray                 # (B, N, m) final controls, float64
    iterations: np.ndarray        # (B,) int, the solver's own iteration count
    status: list[str]             # (B,) short words: converged, max_iter, ...
    own_cost: np.ndarray | None   # (B,) the solver's own final cost in J's convention
    extra: dict = field(default_factory=dict)  # e.g. torch peak memory


class Runner:
    """A solver ready to solve one batch; subclasses implement ``solve`` and ``own_zero_cost``."""

    def solve(self, max_iter: int | None = None) -> Outcome:  # pragma: no cover - abstract
        """Solve from zero controls; ``max_iter`` overrides the configured limit (warm-up)."""
        raise NotImplementedError

    def own_zero_cost(self) -> np.ndarray:  # pragma: no cover - abstract
        """(B,) the solver's own cost model at zero controls, converted to J's convention."""
        raise NotImplementedError

    def settings(self) -> str:  # pragma: no cover - abstract
        """One line describing the configuration, for the report."""
        raise NotImplementedError


def adapter(name: str):
    """The adapter module of solver ``name`` and its fixed options."""
    if name not in SOLVERS:
        raise ValueError(f"unknown solver {name!r}; choose from {sorted(SOLVERS)}")
    module, fixed = SOLVERS[name]
    return importlib.import_module(module), dict(fixed)
