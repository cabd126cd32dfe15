"""One shared float64 NumPy rollout and cost that re-scores every solver's final controls.

Whatever a solver reports about itself, the table's costs come from here: its controls U are
simulated from the same x0 by explicit Euler (``Problem.step``) and scored with the problem's
Q, R, Q_f in the convention of ``benchmarks.problems`` (no implicit ½).
"""

from __future__ import annotations

import numpy as np

from benchmarks.problems import Problem


def rollout(problem: Problem, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """x0 (B, n), U (B, N, m) -> X (B, N+1, n)."""
    x0 = np.asarray(x0, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    X = np.empty((U.shape[0], U.shape[1] + 1, x0.shape[-1]))
    X[:, 0] = x0
    for k in range(U.shape[1]):
        X[:, k + 1] = problem.step(X[:, k], U[:, k])
    return X


def trajectory_cost(problem: Problem, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """J (B,) of X (B, N+1, n), U (B, N, m): Σ xᵀQx + uᵀRu over k < N, plus x_Nᵀ Q_f x_N."""
    Xr = X[:, :-1]
    running = np.einsum("bki,ij,bkj->b", Xr, problem.Q, Xr)
    running += np.einsum("bki,ij,bkj->b", U, problem.R, U)
    xN = X[:, -1]
    return running + np.einsum("bi,ij,bj->b", xN, problem.Qf, xN)


def rescore(problem: Problem, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """J (B,) of the controls U (B, N, m) simulated from x0 (B, n)."""
    U = np.asarray(U, dtype=np.float64)
    if U.ndim != 3 or U.shape[1:] != (problem.horizon, problem.control_dim):
        raise ValueError(
            f"U must be (B, {problem.horizon}, {problem.control_dim}), got {U.shape}"
        )
    return trajectory_cost(problem, rollout(problem, x0, U), U)
