"""Small linear-algebra helpers for the per-step hot paths."""

from __future__ import annotations

import torch
from torch import Tensor

# Below this inner size a multiply and a sum beat a batched matmul (no per-matrix dispatch).
SMALL_MATVEC = 32


def matvec(M: Tensor, v: Tensor) -> Tensor:
    """M v over the last dims: M (..., a, b), v (..., b) -> (..., a), broadcast against each
    other.  The library's one matrix-vector helper (the solvers', the scans', the adjoint's)."""
    if v.shape[-1] <= SMALL_MATVEC:
        return (M * v.unsqueeze(-2)).sum(-1)
    return (M @ v.unsqueeze(-1)).squeeze(-1)


def mm(a: Tensor, b: Tensor) -> Tensor:
    """a @ b. a (B, i, j), b (B, j, k) go to ``torch.bmm`` (no broadcasting logic: about a
    quarter of ``@``'s dispatch time at batch 1); any other shapes to ``torch.matmul``."""
    if a.ndim == 3 and b.ndim == 3 and a.shape[0] == b.shape[0]:
        return torch.bmm(a, b)
    return torch.matmul(a, b)


def symmetric_part(S: Tensor) -> Tensor:
    """½ (S + Sᵀ) over the last two dims (a new tensor)."""
    return (S + S.mT).mul_(0.5)
