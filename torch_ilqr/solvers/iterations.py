"""The iteration driver shared by the sequential and the time-parallel iLQR modes.

``iterate`` owns the per-member bookkeeping: which members still run, their statuses and
iteration counts, the cost history, the logger and progress bar, ``max_iter`` and the final
``ILQRResult``.  A mode (``ilqr.SequentialMode``, ``time_parallel.TimeParallelMode``) supplies
``start`` (the first iterate) and ``step`` (one iteration of the running members); both modes
share the convergence test and the Levenberg–Marquardt schedule below.

A mode's state is a dict of per-member tensors (first dim B); it holds at least
X (B, N+1, n), U (B, N, m), J (B,), mu (B,) (the regularization) and G (B, N, m, 1+n) ([k | K]).
"""

from __future__ import annotations

import time
from typing import Protocol

import torch
from torch import Tensor

from torch_ilqr.solvers.result import ILQRResult, Status

State = dict[str, Tensor]


def rows(idx: Tensor, *tensors: Tensor) -> tuple[Tensor, ...]:
    """The rows idx (K,) of each tensor (first dim B)."""
    return tuple(t.index_select(0, idx) for t in tensors)


class Members:
    """Dynamics, cost and control bounds (a ``ControlBounds`` or None) of the members being
    iterated; ``select`` narrows all three to some of them."""

    def __init__(self, dyn, cost, box=None):
        self.dyn, self.cost, self.box = dyn, cost, box

    def select(self, idx: Tensor) -> Members:
        return Members(self.dyn.select(idx), self.cost.select(idx),
                       None if self.box is None else self.box.select(idx))


class Mode(Protocol):
    """What ``iterate`` needs of a solver mode."""

    name: str

    def start(self, members: Members, x0: Tensor, U: Tensor, X0: Tensor | None
              ) -> tuple[State, Tensor]:
        """The first iterate's state (without mu and G) and (B,) whether it is finite."""

    def step(self, members: Members, state: State) -> tuple[State, Tensor]:
        """One iteration of the members in ``state``: their new state and status (B,)."""


def converged(J_old: Tensor, J_new: Tensor, tol: float) -> Tensor:
    """(B,) the thesis's stopping rule |J_old − J_new| <= tol |J_old|."""
    return (J_old - J_new).abs() <= tol * J_old.abs()


def levenberg_marquardt(mu: Tensor, failed: Tensor, search) -> tuple[Tensor, Tensor]:
    """The relative shift's schedule after a line search (``search``: a ``LineSearch``):
    mu × reg_factor (at least reg_min) where ``failed`` (B,), else mu / reg_factor (0 below
    reg_min).  Returns (mu, (B,) whether it passed reg_max after a failure)."""
    mu_up = torch.clamp(mu * search.reg_factor, min=search.reg_min)
    mu_down = mu / search.reg_factor
    mu_down = torch.where(mu_down < search.reg_min, torch.zeros_like(mu), mu_down)
    mu = torch.where(failed, mu_up, mu_down)
    return mu, failed & (mu > search.reg_max)


def iterate(mode: Mode, members: Members, x0: Tensor, U: Tensor, *, max_iter: int,
            regularization: float, logger=None, progress: bool = False,
            X0: Tensor | None = None) -> ILQRResult:
    """Run ``mode`` from x0 (B, n), U (B, N, m) until every member stopped or ``max_iter``.
    Members that stopped cost no further work; ``regularization`` is every member's first mu."""
    start = time.perf_counter()
    B, N, m = U.shape
    state, finite = mode.start(members, x0, U, X0)
    X = state["X"]
    state["mu"] = torch.full((B,), regularization, dtype=x0.dtype, device=x0.device)
    state["G"] = X.new_zeros(B, N, m, 1 + X.shape[2])
    status = torch.full((B,), int(Status.RUNNING), dtype=torch.long, device=x0.device)
    status[~finite] = int(Status.DIVERGED)
    iters = torch.zeros(B, dtype=torch.long, device=x0.device)
    history = [state["J"].clone()]
    if logger is not None:
        logger.on_iteration(0, state["J"], {"active": B, "mu": state["mu"]})
    bar = progress_bar(max_iter, progress)
    for it in range(1, max_iter + 1):
        idx = (status == int(Status.RUNNING)).nonzero().squeeze(1)
        if idx.numel() == 0:
            break
        if idx.numel() == B:
            state, status = mode.step(members, state)
            iters += 1
        else:
            part = dict(zip(state, rows(idx, *state.values()), strict=True))
            new, status[idx] = mode.step(members.select(idx), part)
            for key, whole in state.items():
                whole[idx] = new[key]
            iters[idx] += 1
        history.append(state["J"].clone())
        report(logger, bar, it, state["J"], idx.numel(), state["mu"])
    return finish(state, iters, status, history, start, logger, bar, mode.name)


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


def finish(state: State, iters: Tensor, status: Tensor, history: list[Tensor], start: float,
           logger, bar, mode: str) -> ILQRResult:
    """Close the bar, mark members still running MAX_ITER and build the result.
    state["G"] (B, N, m, 1+n) holds [k | K]; history the costs after each iteration."""
    if bar is not None:
        bar.close()
    status[status == int(Status.RUNNING)] = int(Status.MAX_ITER)
    G = state["G"]
    result = ILQRResult(
        X=state["X"], U=state["U"], cost=state["J"], iterations=iters,
        converged=status == int(Status.CONVERGED), cost_history=torch.stack(history),
        K=G[..., 1:], k=G[..., 0], status=status, wall_time=time.perf_counter() - start,
        mode=mode,
    )
    if logger is not None:
        logger.on_finish(result)
    return result
