"""A family of quadratic systems of different orders, zero-padded into one batch.

Member k has order r_k <= r (r = the largest order) and occupies the first r_k coordinates of
an r-vector; the padded coordinates have zero dynamics, zero input and (with a zero initial
state) stay zero, so one batched solve equals K separate ones.
Shapes: K members; x (K, ..., r), u (K, ..., m): the member dim comes first.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from torch_ilqr._internal.linalg import matvec
from torch_ilqr.systems.base import ControlSystem
from torch_ilqr.systems.quadratic import QuadraticSystem


def _pad(t: Tensor, shape: tuple[int, ...]) -> Tensor:
    out = t.new_zeros(shape)
    out[tuple(slice(0, s) for s in t.shape)] = t
    return out


class StackedQuadraticSystem(ControlSystem):
    """K quadratic systems xdot_k = A_k x + G_k (x ⊗ x) + B_k u as one batched system.

    Buffers A (K, r, r), G3 (K, r, r, r), B (K, r, m), C (K, p, r), and for reduced members
    V, W (K, n, r) (zero columns beyond each order).  ``orders`` (K,) holds r_k.
    """

    analytic_jacobians = True
    quadratic_vector_field = True  # each member: A x + G (x ⊗ x) + B u

    def __init__(self, systems: Sequence[QuadraticSystem]):
        systems = list(systems)
        if not systems:
            raise ValueError("systems must be a non-empty sequence of QuadraticSystem")
        m = systems[0].control_dim
        p = systems[0].output_dim
        for i, s in enumerate(systems):
            if not isinstance(s, QuadraticSystem):
                raise ValueError(f"systems[{i}] must be a QuadraticSystem, got {type(s).__name__}")
            if (s.control_dim, s.output_dim) != (m, p):
                raise ValueError(f"systems[{i}] has (m, p) = ({s.control_dim}, {s.output_dim}), "
                                 f"expected ({m}, {p}) like systems[0]")
        r = max(s.state_dim for s in systems)
        super().__init__(state_dim=r, control_dim=m)
        self.output_dim = p
        self.batch_size = len(systems)
        self.register_buffer("orders", torch.tensor([s.state_dim for s in systems]))
        self.register_buffer("A", torch.stack([_pad(s.A, (r, r)) for s in systems]))
        self.register_buffer("G3", torch.stack([_pad(s.G.dense(), (r, r, r)) for s in systems]))
        self.register_buffer("B", torch.stack([_pad(s.B, (r, m)) for s in systems]))
        self.register_buffer("C", torch.stack([_pad(s.C, (p, r)) for s in systems]))
        self._derive()
        if all(hasattr(s, "V") for s in systems):
            n = systems[0].V.shape[0]
            self.register_buffer("V", torch.stack([_pad(s.V, (n, r)) for s in systems]))
            self.register_buffer("W", torch.stack([_pad(s.W, (n, r)) for s in systems]))

    def _derive(self) -> None:
        """Hot-path forms: F = [A | G3 as (r, r²) | B] acting on [x; x ⊗ x; u], and the
        symmetrized Gs (K, r², r) with f_x = A + (Gs x).reshape(r, r)."""
        K, r = self.A.shape[:2]
        G2 = self.G3.reshape(K, r, r * r)
        self.register_buffer("F", torch.cat([self.A, G2, self.B], dim=-1), persistent=False)
        Gs = self.G3 + self.G3.transpose(-1, -2)
        self.register_buffer("Gs", Gs.reshape(K, r * r, r), persistent=False)

    def extra_repr(self) -> str:
        return f"members={self.batch_size}, orders={self.orders.tolist()}"

    def select(self, idx: Tensor) -> StackedQuadraticSystem:
        """The members ``idx`` (a new module sharing nothing mutable with this one)."""
        new = StackedQuadraticSystem.__new__(StackedQuadraticSystem)
        ControlSystem.__init__(new, self.state_dim, self.control_dim)
        new.output_dim = self.output_dim
        new.batch_size = int(idx.numel())
        for name, buf in self._buffers.items():
            new.register_buffer(name, buf.index_select(0, idx.to(buf.device)),
                                persistent=name in self._persistent_names())
        return new

    def _persistent_names(self) -> set[str]:
        return {n for n in self._buffers if n not in self._non_persistent_buffers_set}

    @staticmethod
    def _members(x: Tensor, M: Tensor) -> Tensor:
        """M (K, a, b) viewed to broadcast against x (K, ..., b)."""
        return M.reshape(M.shape[0], *([1] * (x.ndim - 2)), *M.shape[1:])

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        """x (K, ..., r), u (K, ..., m) -> (K, ..., r), as one product F [x; x ⊗ x; u]."""
        xx = (x.unsqueeze(-1) * x.unsqueeze(-2)).flatten(-2)
        if u.shape[:-1] != x.shape[:-1]:
            u = u.expand(*x.shape[:-1], u.shape[-1])
        z = torch.cat([x, xx, u], dim=-1)
        return matvec(self.F if x.ndim == 2 else self._members(z, self.F), z)

    def jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """f_x = A_k + G_k (x ⊗ I + I ⊗ x) (K, ..., r, r), f_u = B_k (K, ..., r, m)."""
        r = self.state_dim
        # one (r², r) x (r, M) product per member over its M = x[k].numel() / r states: a
        # broadcast Gs @ x[..., None] would first expand Gs to (K, ..., r², r)
        xk = x.reshape(x.shape[0], -1, r)
        Gx = (self.Gs @ xk.mT).mT.reshape(*x.shape[:-1], r, r)
        fx = self._members(x, self.A) + Gx
        fu = self._members(u, self.B).expand(*u.shape[:-1], *self.B.shape[1:])
        return fx, fu

    def output(self, x: Tensor) -> Tensor:
        """y_k = C_k x (K, ..., p)."""
        return (self._members(x, self.C) @ x.unsqueeze(-1)).squeeze(-1)

    def lift(self, x: Tensor) -> Tensor:
        """V_k x (K, ..., n) from ROM states (K, ..., r)."""
        return (self._members(x, self.V) @ x.unsqueeze(-1)).squeeze(-1)

    def restrict(self, x: Tensor) -> Tensor:
        """W_kᵀ x (K, ..., r) from full states x (..., n) (shared) or (K, ..., n)."""
        if x.ndim == 1 or x.shape[0] != self.batch_size:
            x = x.expand(self.batch_size, *x.shape)
        Wt = self.W.mT
        return (self._members(x, Wt) @ x.unsqueeze(-1)).squeeze(-1)
