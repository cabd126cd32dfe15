"""Multi-start iLQR (thesis Sec. 2.4.1): the given initial control plus random ones, solved
as one batch; the lowest-cost converged member wins."""

from __future__ import annotations

import torch
from torch import Tensor

from torch_ilqr.solvers.ilqr import ILQR
from torch_ilqr.solvers.result import ILQRResult


def multistart(solver: ILQR, x0: Tensor, U0: Tensor, num_starts: int, *, scale: float = 0.1,
               generator: torch.Generator | None = None) -> tuple[ILQRResult, int, ILQRResult]:
    """Solve from U0 (N, m) and ``num_starts`` draws U0 + scale·N(0, 1), all in one batch.

    x0 (n,).  Returns (best member as an unbatched result, its index, the whole batch).
    Member 0 is U0 itself.  The best is the lowest cost among converged members, or among all
    members when none converged.
    """
    if num_starts < 0:
        raise ValueError(f"num_starts must be >= 0, got {num_starts}")
    if U0.ndim != 2:
        raise ValueError(f"U0 must be one initial control (N, m), got {tuple(U0.shape)}")
    noise = torch.randn(num_starts, *U0.shape, generator=generator, dtype=U0.dtype)
    starts = torch.cat([U0.unsqueeze(0), U0 + scale * noise.to(U0.device)])
    batch = solver.solve(x0, starts)
    ranked = torch.where(batch.converged, batch.cost, torch.full_like(batch.cost, float("inf")))
    if not bool(batch.converged.any()):
        ranked = torch.nan_to_num(batch.cost, nan=float("inf"))
    best = int(ranked.argmin())
    return batch.member(best), best, batch
