"""The linearization the thesis's published Burgers numbers match (an ablation of iLQR's
consistent step Jacobians; docs/corrections.md).  Shapes x (..., n), u (..., m)."""

from __future__ import annotations

import torch

from torch_ilqr.dynamics import DiscreteDynamics, DiscretizedSystem


class ThesisLinearization(DiscreteDynamics):
    """The thesis-linearization ablation: step as the wrapped dynamics, but linearize as
    A_k = I + dt f_x(x_k, u_k), B_k = f_u (= B): dt is left out of B_k, as the published
    Burgers numbers suggest the thesis did."""

    def __init__(self, inner: DiscretizedSystem):
        super().__init__(state_dim=inner.state_dim, control_dim=inner.control_dim)
        self.inner = inner

    def step(self, x, u):
        return self.inner.step(x, u)

    def rollout(self, x0, U):
        return self.inner.rollout(x0, U)

    def step_jacobians(self, x, u, x_next=None):
        fx, fu = self.inner.system.jacobians(x, u)
        eye = torch.eye(self.state_dim, dtype=x.dtype, device=x.device)
        return eye + self.inner.dt * fx, fu

    def select(self, idx):
        return ThesisLinearization(self.inner.select(idx))
