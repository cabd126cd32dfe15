"""Two-link arm in the horizontal plane, thesis eqs. (4.4)-(4.7) (Li & Todorov 2004)."""

from __future__ import annotations

import torch
from torch import Tensor

from torch_ilqr.systems.base import ControlSystem


class TwoLinkArm(ControlSystem):
    """θ̈ = M(θ)⁻¹ (u − C(θ, θ̇) − B θ̇).   x = (θ1, θ2, θ̇1, θ̇2) (..., 4), u (..., 2).

    M = [[d1 + 2 d2 cos θ2, d3 + d2 cos θ2], [d3 + d2 cos θ2, d3]],
    C = d2 sin θ2 · (−θ̇2 (2 θ̇1 + θ̇2), θ̇1²), (d1, d2, d3) = (I1 + I2 + m2 l1², m2 l1 s2, I2).
    Defaults: the thesis's parameters (m1 and l2, s1 do not enter the torque-driven model).
    """

    def __init__(self, m1: float = 1.4, m2: float = 1.1, l1: float = 0.3, l2: float = 0.33,
                 s1: float = 0.11, s2: float = 0.16, I1: float = 0.025, I2: float = 0.045,
                 b11: float = 0.05, b12: float = 0.025, b21: float = 0.025, b22: float = 0.05):
        super().__init__(state_dim=4, control_dim=2)
        self.params = dict(m1=m1, m2=m2, l1=l1, l2=l2, s1=s1, s2=s2, I1=I1, I2=I2)
        self.d1 = I1 + I2 + m2 * l1**2
        self.d2 = m2 * l1 * s2
        self.d3 = I2
        self.register_buffer("friction", torch.tensor([[b11, b12], [b21, b22]],
                                                      dtype=torch.float64))

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        th2, dth = x[..., 1], x[..., 2:]
        dth1, dth2 = dth[..., 0], dth[..., 1]
        c2, s2 = torch.cos(th2), torch.sin(th2)
        m11 = self.d1 + 2.0 * self.d2 * c2
        m12 = self.d3 + self.d2 * c2
        m22 = self.d3
        coriolis = torch.stack((-dth2 * (2.0 * dth1 + dth2), dth1 * dth1), -1) * (
            self.d2 * s2
        ).unsqueeze(-1)
        rhs = u - coriolis - dth @ self.friction.to(x).mT
        det = m11 * m22 - m12 * m12
        # explicit 2x2 inverse: M⁻¹ = [[m22, −m12], [−m12, m11]] / det
        acc1 = (m22 * rhs[..., 0] - m12 * rhs[..., 1]) / det
        acc2 = (m11 * rhs[..., 1] - m12 * rhs[..., 0]) / det
        return torch.cat((dth, torch.stack((acc1, acc2), -1)), dim=-1)
