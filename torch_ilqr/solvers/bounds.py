"""Control bounds lower <= u_k <= upper for the solver: checks, per-member selection, clamping,
and the choice of the compiled bounded backward pass (``ControlBounds.compiled_backward``).

Shapes: lower, upper broadcastable to (B, N, m) (a scalar, (m,), (N, m), (B, 1, m), ...);
±inf entries are unbounded.  ``ControlBounds.resolve`` expands them to (B, N, m) for a solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch
from torch import Tensor

from torch_ilqr._internal.sparse import to_dense
from torch_ilqr._internal.validation import as_tensor
from torch_ilqr.costs.quadratic import QuadraticCost
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.compiled_box import box_backward
from torch_ilqr.lq.riccati import BackwardPass


def check_bounds(lower, upper) -> tuple[Tensor, Tensor] | None:
    """(lower, upper) as float64 tensors, or None when both are None or entirely infinite.

    Raises ValueError for NaN entries, lower = +inf, upper = −inf, or lower > upper.
    """
    if lower is None and upper is None:
        return None
    lo = torch.tensor(-float("inf")) if lower is None else as_tensor(lower, "u_lower")
    hi = (torch.tensor(float("inf")) if upper is None
          else as_tensor(upper, "u_upper", dtype=lo.dtype))
    for t, name in ((lo, "u_lower"), (hi, "u_upper")):
        if bool(torch.isnan(t).any()):
            raise ValueError(f"{name} must not contain NaN (use ±inf for unbounded entries)")
    if bool((lo == float("inf")).any()) or bool((hi == -float("inf")).any()):
        raise ValueError("u_lower must be < +inf and u_upper > -inf everywhere")
    try:
        lo_b, hi_b = torch.broadcast_tensors(lo, hi)
    except RuntimeError as exc:
        raise ValueError(f"u_lower {tuple(lo.shape)} and u_upper {tuple(hi.shape)} must "
                         "broadcast to (B, N, m)") from exc
    if bool((lo_b > hi_b).any()):
        bad = int((lo_b > hi_b).sum())
        raise ValueError(f"u_lower must be <= u_upper, but {bad} entries have lower > upper")
    if bool(torch.isinf(lo_b).all()) and bool(torch.isinf(hi_b).all()):
        return None
    return lo, hi


@dataclass(frozen=True)
class ControlBounds:
    """lower, upper (B, N, m) for the members of one solve."""

    lower: Tensor
    upper: Tensor

    @classmethod
    def resolve(cls, bounds: tuple[Tensor, Tensor] | None, U: Tensor) -> ControlBounds | None:
        """Bounds expanded to U's (B, N, m) and dtype; U must satisfy them (a feasible start)."""
        if bounds is None:
            return None
        shape = tuple(U.shape)
        try:
            lo, hi = (b.to(dtype=U.dtype, device=U.device).expand(shape) for b in bounds)
        except RuntimeError as exc:
            raise ValueError(f"u_lower {tuple(bounds[0].shape)} and u_upper "
                             f"{tuple(bounds[1].shape)} must broadcast to U's (B, N, m) = "
                             f"{shape}") from exc
        outside = (U < lo) | (U > hi)
        if bool(outside.any()):
            raise ValueError(f"U0 must satisfy u_lower <= U0 <= u_upper (a feasible start), but "
                             f"{int(outside.sum())} entries are outside; pass "
                             "U0.clamp(u_lower, u_upper)")
        return cls(lo, hi)

    def select(self, idx: Tensor) -> ControlBounds:
        return ControlBounds(self.lower.index_select(0, idx), self.upper.index_select(0, idx))

    def clamp(self, u: Tensor, t: int) -> Tensor:
        """u (B, m) clamped to step t's box (min(max(u, lower_t), upper_t), one call)."""
        lower, upper = self._steps
        return torch.clamp(u, lower[t], upper[t])

    @cached_property
    def _steps(self) -> tuple[tuple[Tensor, ...], tuple[Tensor, ...]]:
        """lower.unbind(1), upper.unbind(1): the per-step views, made once per bounds."""
        return self.lower.unbind(1), self.upper.unbind(1)

    def deltas(self, U: Tensor) -> tuple[tuple[Tensor, ...], tuple[Tensor, ...]]:
        """Per step, the box of δu = u − U_t: (lower − U).unbind(1), (upper − U).unbind(1)."""
        return (self.lower - U).unbind(1), (self.upper - U).unbind(1)

    def compiled_backward(self, jac, X: Tensor, U: Tensor, cost, mu: Tensor | None,
                          method: str) -> BackwardPass | None:
        """The bounded backward pass by the compiled sweep (``lq.compiled_box``) where it
        runs: ``method="auto"``, a QuadraticCost, dense Jacobians, CPU tensors without grad,
        numba installed.  Returns a ``BackwardPass``, or None (the caller runs the torch
        sweep)."""
        if method != "auto" or not isinstance(cost, QuadraticCost) or jac.sparse is not None:
            return None
        Q, Qf = to_dense(cost.Q), to_dense(cost.Qf)
        if mu is not None and not bool(mu.any()):
            mu = None
        inputs = (jac.A, jac.Bu, X, U, Q, cost.R, Qf, self.lower) + (() if mu is None else (mu,))
        if not compiled_lq.applies(*inputs):
            return None
        qx, ru, sN = cost.gradients(X, U)
        if not compiled_lq.applies(qx, ru, sN):
            return None
        G, d1, d2, pd, finite = box_backward(jac.A, jac.Bu, Q, cost.R, Qf, qx, ru, sN,
                                             self.lower - U, self.upper - U, mu)
        return BackwardPass(G, d1, d2, pd & finite, finite)
