"""Jacobians by automatic differentiation, all (member, step) pairs in one vmapped call."""

from __future__ import annotations

import torch
from torch import Tensor


def autograd_jacobians(fn, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
    """Jacobians of ``fn(x, u) -> (..., n)`` w.r.t. x and u, one vmapped jacrev call.

    x (..., n), u (..., m) with equal leading dims; returns (..., n, n), (..., n, m).
    """
    lead = x.shape[:-1]
    xf = x.reshape(-1, x.shape[-1])
    uf = u.reshape(-1, u.shape[-1])
    jac = torch.func.vmap(torch.func.jacrev(fn, argnums=(0, 1)))
    fx, fu = jac(xf, uf)
    return fx.reshape(*lead, *fx.shape[-2:]), fu.reshape(*lead, *fu.shape[-2:])
