"""Small linear-algebra helpers for the per-step hot paths."""

from __future__ import annotations

from torch import Tensor

# Below this inner size a multiply and a sum beat a batched matmul (no per-matrix dispatch).
SMALL_MATVEC = 32


def matvec(M: Tensor, v: Tensor) -> Tensor:
    """M v over the last dims: M (..., a, b), v (..., b) -> (..., a)."""
    if v.shape[-1] <= SMALL_MATVEC:
        return (M * v.unsqueeze(-2)).sum(-1)
    return (M @ v.unsqueeze(-1)).squeeze(-1)
