"""Bookkeeping shared by the sequential and the time-parallel iLQR loops: the progress bar,
the per-iteration report and the final ILQRResult."""

from __future__ import annotations

import time

import torch
from torch import Tensor

from torch_ilqr.solvers.result import ILQRResult, Status


def progress_bar(total: int, enabled: bool):
    """A tqdm bar over ``total`` iterations, or None when not ``enabled``."""
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="iLQR", disable=None, leave=False)


def report(logger, bar, it: int, J: Tensor, active: int, mu: Tensor) -> None:
    """Iteration ``it`` to the logger's ``on_iteration`` and the bar (either may be None)."""
    if logger is not None:
        logger.on_iteration(it, J, {"active": active, "mu": mu})
    if bar is not None:
        bar.update(1)
        bar.set_postfix(J_min=float(J.min()), active=int(active))


def finish(X: Tensor, U: Tensor, J: Tensor, G: Tensor, iters: Tensor, status: Tensor,
           history: list[Tensor], start: float, logger, bar) -> ILQRResult:
    """Close the bar, mark members still running MAX_ITER and build the result.
    G (B, N, m, 1+n) holds [k | K]; history the costs after each iteration."""
    if bar is not None:
        bar.close()
    status[status == int(Status.RUNNING)] = int(Status.MAX_ITER)
    result = ILQRResult(
        X=X, U=U, cost=J, iterations=iters, converged=status == int(Status.CONVERGED),
        cost_history=torch.stack(history), K=G[..., 1:], k=G[..., 0], status=status,
        wall_time=time.perf_counter() - start,
    )
    if logger is not None:
        logger.on_finish(result)
    return result
