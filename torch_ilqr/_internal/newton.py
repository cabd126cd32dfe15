"""The Newton tolerance of implicit (backward-Euler) steps, floored at the dtype's rounding."""

from __future__ import annotations

import torch
from torch import Tensor

# terms of a backward-Euler residual r = y − x − dt f(y, u) each rounded once: y, x, dt f
RESIDUAL_TERMS = 3.0


def newton_tolerance(newton_tol: float, xmax: Tensor, jacobian_bound: Tensor | float = 0.0
                     ) -> Tensor:
    """Per-member Newton tolerance (...,) on max|r| for backward Euler, from xmax = max|x|
    (...,): max(newton_tol, floor) (1 + max|x|) with the rounding floor of r in x's dtype,
    floor = eps (RESIDUAL_TERMS + ``jacobian_bound``), ``jacobian_bound`` a bound on
    ‖dt ∂f/∂y‖∞ (the rounding of dt f(y, u) amplified; 0 where none is known yet)."""
    floor = torch.finfo(xmax.dtype).eps * (RESIDUAL_TERMS + jacobian_bound)
    return torch.clamp(torch.as_tensor(floor, dtype=xmax.dtype, device=xmax.device),
                       min=newton_tol) * (1.0 + xmax)
