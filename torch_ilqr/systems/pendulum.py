"""Inverted pendulum, thesis eqs. (4.1)-(4.2): x = (angle from upright, angular velocity)."""

from __future__ import annotations

import torch
from torch import Tensor

from torch_ilqr._internal.validation import check_positive
from torch_ilqr.systems.base import ControlSystem


class InvertedPendulum(ControlSystem):
    """x1' = x2,  x2' = (g/l) sin x1 − μ/(m l²) x2 + u/(m l²).   x (..., 2), u (..., 1).

    Defaults are the thesis's (and Li & Todorov's) parameters: m = l = 1, g = 9.8, μ = 0.01.
    """

    analytic_jacobians = True

    def __init__(self, mass: float = 1.0, length: float = 1.0, gravity: float = 9.8,
                 friction: float = 0.01):
        super().__init__(state_dim=2, control_dim=1)
        self.mass = check_positive(mass, "mass")
        self.length = check_positive(length, "length")
        self.gravity = float(gravity)
        if friction < 0:
            raise ValueError(f"friction must be >= 0, got {friction}")
        self.friction = float(friction)

    def extra_repr(self) -> str:
        return (f"mass={self.mass}, length={self.length}, gravity={self.gravity}, "
                f"friction={self.friction}")

    @property
    def _coefficients(self) -> tuple[float, float, float]:
        ml2 = self.mass * self.length**2
        return self.gravity / self.length, self.friction / ml2, 1.0 / ml2

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        a, c, b = self._coefficients
        x1, x2 = x.unbind(-1)  # (the coefficients may be tensors: out-of-place products)
        return torch.stack((x2, a * torch.sin(x1) - c * x2 + b * u.select(-1, 0)), dim=-1)

    def jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        a, c, b = self._coefficients
        fx = x.new_zeros(*x.shape[:-1], 2, 2)
        fx[..., 0, 1] = 1.0
        fx[..., 1, 0] = a * torch.cos(x[..., 0])
        fx[..., 1, 1] = -c
        fu = x.new_zeros(*x.shape[:-1], 2, 1)
        fu[..., 1, 0] = b
        return fx, fu
