"""Random disturbances for robustness studies: smooth periodic fields on a 1-D mesh."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def smooth_periodic_fields(nodes: Tensor, count: int, scale: float, modes: int,
                           generator: torch.Generator | None = None) -> Tensor:
    """(count, n) fields Σ_{k=1..modes} a_k sin(2πkξ) + b_k cos(2πkξ) at ``nodes`` ξ (n,) in
    [0, 1), with a_k, b_k ~ N(0, scale² / modes) i.i.d., so that the RMS is ≈ ``scale``."""
    if isinstance(count, bool) or int(count) != count or count < 1:
        raise ValueError(f"count must be an integer >= 1, got {count!r}")
    if isinstance(modes, bool) or int(modes) != modes or modes < 1:
        raise ValueError(f"modes must be an integer >= 1, got {modes!r}")
    if not scale >= 0:
        raise ValueError(f"scale must be >= 0, got {scale!r}")
    k = torch.arange(1, int(modes) + 1, dtype=nodes.dtype, device=nodes.device)[:, None]
    coef = torch.randn(int(count), 2, int(modes), 1, generator=generator, dtype=nodes.dtype)
    coef = coef.to(nodes.device) * (scale / math.sqrt(modes))
    phase = 2 * math.pi * k * nodes
    return (coef[:, 0] * torch.sin(phase) + coef[:, 1] * torch.cos(phase)).sum(1)
