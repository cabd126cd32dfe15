"""A quadratic model whose linear (viscous) part is scaled per batch member: model mismatch.

xdot_b = f_b A x + G(x ⊗ x) + B u for member b, with factors f (B,).  For Burgers,
A = −ε M⁻¹K is linear in the viscosity ε, so member b is the model with viscosity f_b ε.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torch_ilqr.systems.base import ControlSystem
from torch_ilqr.systems.quadratic import QuadraticSystem


class ViscosityBatch(ControlSystem):
    """``model`` with its A scaled by ``factors`` (B,) > 0, one factor per member.

    x (B, ..., n), u (B, ..., m): the leading dim is the member.  Analytic Jacobians
    f_x = f_b A + G (x ⊗ I + I ⊗ x), f_u = B; ``select(idx)`` keeps members idx.
    """

    analytic_jacobians = True

    def __init__(self, model: QuadraticSystem, factors: Tensor):
        super().__init__(model.state_dim, model.control_dim)
        if not isinstance(factors, Tensor) or factors.ndim != 1 or not bool((factors > 0).all()):
            shape = tuple(factors.shape) if isinstance(factors, Tensor) else type(factors)
            raise ValueError(f"factors must be a (B,) tensor of positive numbers, got {shape}")
        self.model = model
        self.register_buffer("factors", factors.to(model.A.dtype))
        self.batch_size = factors.shape[0]

    def _factor(self, x: Tensor) -> Tensor:
        if x.shape[0] != self.batch_size:
            raise ValueError(f"x must have the {self.batch_size} members as its leading dim, "
                             f"got shape {tuple(x.shape)}")
        return self.factors.reshape(-1, *([1] * (x.ndim - 1)))

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        f = self.model
        return self._factor(x) * (x @ f.A.mT) + f.G(x) + u @ f.B.mT

    def jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        f = self.model
        fx = self._factor(x).unsqueeze(-1) * f.A + f.G.jacobian(x)
        return fx, f.B.expand(*u.shape[:-1], *f.B.shape)

    def select(self, idx: Tensor) -> ViscosityBatch:
        return ViscosityBatch(self.model, self.factors.index_select(0, idx))


def viscosity_batch(model: QuadraticSystem, factors) -> ViscosityBatch:
    """``ViscosityBatch(model, torch.as_tensor(factors))`` for a list or tensor of factors."""
    return ViscosityBatch(model, torch.as_tensor(factors, dtype=model.A.dtype))
