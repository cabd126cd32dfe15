"""Quadratic cost of eq. (2.2), batched over problems.

J = (x_N − x*)ᵀ Q_f (x_N − x*) + Σ_{k=0}^{N−1} (x_k − x*_r)ᵀ Q (x_k − x*_r) + u_kᵀ R u_k

with x* = ``target`` and x*_r = ``running_target`` (default: the same target; the thesis's
eq. (2.2) uses 0 for the running term, which is ``running_target=0``).
Shapes: X (..., N+1, n), U (..., N, m) -> J (...).
"""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

from torch_ilqr._validation import as_tensor, check_finite, check_psd, check_shape


class QuadraticCost(nn.Module):
    """J(X, U) of eq. (2.2). Q, Q_f symmetric PSD (n, n); R symmetric PD (m, m); target (n,)."""

    def __init__(self, Q, R, Qf, target=None, running_target=None):
        super().__init__()
        Q = as_tensor(Q, "Q")
        R = as_tensor(R, "R", dtype=Q.dtype)
        Qf = as_tensor(Qf, "Qf", dtype=Q.dtype)
        check_psd(Q, "Q", strict=False)
        check_psd(Qf, "Qf", strict=False)
        check_psd(R, "R", strict=True)
        n, m = Q.shape[0], R.shape[0]
        check_shape(Qf, "Qf", (n, n))
        target = torch.zeros(n, dtype=Q.dtype) if target is None else as_tensor(target, "target")
        check_shape(target, "target", (n,))
        check_finite(target, "target")
        running = target if running_target is None else as_tensor(running_target, "running_target")
        if running.ndim == 0:
            running = running.expand(n).clone()
        check_shape(running, "running_target", (n,))
        check_finite(running, "running_target")
        self.state_dim, self.control_dim = n, m
        self.register_buffer("Q", Q)
        self.register_buffer("R", R)
        self.register_buffer("Qf", Qf)
        self.register_buffer("target", target.to(Q.dtype))
        self.register_buffer("running_target", running.to(Q.dtype))

    def extra_repr(self) -> str:
        return f"state_dim={self.state_dim}, control_dim={self.control_dim}"

    def like(self, x: Tensor) -> QuadraticCost:
        """This cost with its matrices on x's dtype and device (self when they already are)."""
        if self.Q.dtype == x.dtype and self.Q.device == x.device:
            return self
        return copy.deepcopy(self).to(dtype=x.dtype, device=x.device)

    def running(self, X: Tensor, U: Tensor) -> Tensor:
        """Per-step cost. X (..., N, n), U (..., N, m) -> (..., N)."""
        dx = X - self.running_target
        return (dx * (dx @ self.Q)).sum(-1) + (U * (U @ self.R)).sum(-1)

    def terminal(self, x: Tensor) -> Tensor:
        """x (..., n) -> (...)."""
        dx = x - self.target
        return (dx * (dx @ self.Qf)).sum(-1)

    def evaluate(self, X: Tensor, U: Tensor) -> Tensor:
        """J per member. X (..., N+1, n), U (..., N, m) -> (...)."""
        return self.running(X[..., :-1, :], U).sum(-1) + self.terminal(X[..., -1, :])

    def forward(self, X: Tensor, U: Tensor) -> Tensor:
        return self.evaluate(X, U)

