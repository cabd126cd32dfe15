"""Batched box-constrained convex QP by projected Newton (Bertsekas 1982; the ``boxQP`` of
Tassa, Mansard & Todorov, ICRA 2014, used by box-DDP's backward pass).

    minimize ½ xᵀ H x + gᵀ x   subject to  lower <= x <= upper      (elementwise)

Shapes: H (..., m, m) symmetric positive definite, g, lower, upper (..., m) (broadcastable;
±inf entries are unbounded).  Every leading index is its own problem, solved at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

# the projected Newton's defaults (shared with the compiled sweep, ``lq.compiled_box``)
BOX_QP_MAX_ITER, BOX_QP_TOL, BOX_QP_ARMIJO, BOX_QP_MAX_BACKTRACKS = 100, 1e-13, 0.1, 30


@dataclass(frozen=True)
class BoxQPResult:
    x: Tensor     # (..., m) the minimizer
    free: Tensor  # (..., m) bool: not clamped (a clamped entry sits on a bound, pushed out)
    ok: Tensor    # (...) bool: H restricted to the free set was positive definite
    iterations: int


def free_solve(H: Tensor, free: Tensor, rhs: Tensor) -> tuple[Tensor, Tensor]:
    """y with H_ff y_f = rhs_f and y_c = 0 on the clamped rows, and whether H_ff is PD.

    H (..., m, m), free (..., m) bool, rhs (..., m, k).  The clamped rows and columns of H
    are replaced by the identity, so one batched Cholesky solves every member's free block.
    """
    both = free.unsqueeze(-1) & free.unsqueeze(-2)
    eye = torch.eye(H.shape[-1], dtype=H.dtype, device=H.device)
    Hf = torch.where(both, H, eye)
    rhs = torch.where(free.unsqueeze(-1), rhs, torch.zeros((), dtype=rhs.dtype))
    if H.shape[-1] == 1:
        return rhs / Hf, Hf[..., 0, 0] > 0
    chol, info = torch.linalg.cholesky_ex(Hf)
    return torch.cholesky_solve(rhs, chol), info == 0


def _clamped(x: Tensor, grad: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    return ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))


def _objective(H: Tensor, g: Tensor, x: Tensor) -> Tensor:
    return (x * (0.5 * (H @ x.unsqueeze(-1)).squeeze(-1) + g)).sum(-1)


def box_qp(H: Tensor, g: Tensor, lower: Tensor, upper: Tensor, x0: Tensor | None = None, *,
           max_iter: int = BOX_QP_MAX_ITER, tol: float = BOX_QP_TOL,
           armijo: float = BOX_QP_ARMIJO, max_backtracks: int = BOX_QP_MAX_BACKTRACKS
           ) -> BoxQPResult:
    """Solve the box QP for every leading index of H (..., m, m), g (..., m).

    Each iteration fixes the clamped set (entries on a bound whose gradient, or else whose
    Newton step, points out), takes the Newton step on the free entries, and backtracks
    along the projection onto the box (Armijo ``armijo``) until the objective decreases.
    It stops when the free entries' gradient is below ``tol`` relative to |g| + |H| |x|.
    ``x0`` (default 0) is projected onto the box first.  m = 1 is the closed form
    clamp(−g/H, lower, upper).
    """
    m = H.shape[-1]
    lead = torch.broadcast_shapes(H.shape[:-2], g.shape[:-1], lower.shape[:-1], upper.shape[:-1])
    H = H.expand(*lead, m, m)
    g, lower, upper = (t.expand(*lead, m) for t in (g, lower, upper))
    if m == 1:
        h = H[..., 0]
        x = torch.minimum(torch.maximum(-g / h, lower), upper)
        return BoxQPResult(x, ~_clamped(x, g + h * x, lower, upper), h[..., 0] > 0, 1)
    x = torch.zeros_like(g) if x0 is None else x0.expand(*lead, m)
    x = torch.minimum(torch.maximum(x, lower), upper)
    ok = torch.ones(lead, dtype=torch.bool, device=g.device)
    running = ok.clone()
    done = 0
    for done in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        grad = g + (H @ x.unsqueeze(-1)).squeeze(-1)
        free = ~_clamped(x, grad, lower, upper)
        scale = g.abs() + (H.abs() @ x.abs().unsqueeze(-1)).squeeze(-1) + 1e-300
        small = torch.where(free, grad.abs() / scale, torch.zeros_like(grad)).amax(-1) <= tol
        running &= ~small
        if not bool(running.any()):
            break
        for _ in range(m):  # entries on a bound that the Newton step leaves: clamp, re-solve
            d, pd = free_solve(H, free, -grad.unsqueeze(-1))
            d = d.squeeze(-1)
            out = free & (((x <= lower) & (d < 0)) | ((x >= upper) & (d > 0)))
            if not bool(out.any()):
                break
            free = free & ~out
        ok &= pd | ~running
        running &= pd
        f0 = _objective(H, g, x)
        step = torch.ones(lead, dtype=g.dtype, device=g.device)
        todo = running.clone()
        x_new = x.clone()
        for _ in range(max_backtracks):
            trial = torch.minimum(torch.maximum(x + step.unsqueeze(-1) * d, lower), upper)
            decrease = _objective(H, g, trial) - f0
            good = todo & (decrease <= armijo * (grad * (trial - x)).sum(-1))
            x_new = torch.where(good.unsqueeze(-1), trial, x_new)
            todo &= ~good
            if not bool(todo.any()):
                break
            step = torch.where(todo, 0.5 * step, step)
        running &= ~todo  # no decrease along the projected arc: stationary to rounding
        x = x_new
    grad = g + (H @ x.unsqueeze(-1)).squeeze(-1)
    return BoxQPResult(x, ~_clamped(x, grad, lower, upper), ok, done)
