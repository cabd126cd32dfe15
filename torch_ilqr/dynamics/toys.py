"""The discrete-time quadratic toys of Section 2.4, where iLQR's weaknesses show.

Both are ``DiscreteDynamics`` with analytic Jacobians.  Shapes x (..., n), u (..., m).
"""

from __future__ import annotations

import torch
from torch import Tensor

from torch_ilqr._internal.validation import as_tensor, check_finite, check_shape
from torch_ilqr.dynamics import DiscreteDynamics


class LinearStateQuadraticControl(DiscreteDynamics):
    """Eq. (2.25): x_{k+1} = A x_k + (u_kᵀ B_i u_k)_i.  A (n, n); B (n, m, m), or (m, m) for n=1.

    Its control Jacobian (B_i + B_iᵀ) u vanishes at u = 0, so a zero initial control is a
    fixed point of iLQR (Sec. 2.4.1).
    """

    def __init__(self, A, B):
        A = as_tensor(A, "A")
        B = as_tensor(B, "B", dtype=A.dtype)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be a square (n, n) matrix, got {tuple(A.shape)}")
        n = A.shape[0]
        if B.ndim == 2:
            B = B.unsqueeze(0)
        check_shape(B, "B", (n, B.shape[-1], B.shape[-1]))
        check_finite(A, "A")
        check_finite(B, "B")
        super().__init__(state_dim=n, control_dim=B.shape[-1])
        self.register_buffer("A", A)
        self.register_buffer("B", B)

    def step(self, x: Tensor, u: Tensor) -> Tensor:
        return x @ self.A.mT + torch.einsum("...j,ijk,...k->...i", u, self.B, u)

    def step_jacobians(self, x, u, x_next=None):
        fu = torch.einsum("ijk,...k->...ij", self.B + self.B.mT, u)
        return self.A.expand(*x.shape[:-1], *self.A.shape), fu


class QuadraticStateLinearControl(DiscreteDynamics):
    """Eq. (2.26): x_{k+1} = (x_kᵀ A_i x_k)_i + B u_k [+ (x_kᵀ D_i u_k)_i].

    A (n, n, n), or (n, n) for n=1; B (n, m); D (n, n, m) an optional bilinear coupling.
    Its state Jacobian (A_i + A_iᵀ) x + D_i u vanishes at x = 0, u = 0 (Sec. 2.4.2).  Without
    D, a zero start changes only u_{N-1} and then stops (Proposition 2 does not hold as
    printed: A_k stays 0 for k < N).  With D the Jacobian grows wherever u moved, so
    iteration i reaches u_{N-i}: the >= N iterations the thesis describes.
    """

    def __init__(self, A, B, D=None):
        A = as_tensor(A, "A")
        B = as_tensor(B, "B", dtype=A.dtype)
        if A.ndim == 2:
            A = A.unsqueeze(0)
        n = A.shape[0]
        check_shape(A, "A", (n, n, n))
        if B.ndim == 1:
            B = B.unsqueeze(0)
        check_shape(B, "B", (n, None))
        m = B.shape[1]
        D = torch.zeros(n, n, m, dtype=A.dtype) if D is None else as_tensor(D, "D", dtype=A.dtype)
        if D.ndim == 2 and n == 1:
            D = D.unsqueeze(0)
        check_shape(D, "D", (n, n, m))
        for t, name in ((A, "A"), (B, "B"), (D, "D")):
            check_finite(t, name)
        super().__init__(state_dim=n, control_dim=m)
        self.register_buffer("A", A)
        self.register_buffer("B", B)
        self.register_buffer("D", D)

    def step(self, x: Tensor, u: Tensor) -> Tensor:
        quad = torch.einsum("...j,ijk,...k->...i", x, self.A, x)
        return quad + u @ self.B.mT + torch.einsum("...j,ijl,...l->...i", x, self.D, u)

    def step_jacobians(self, x, u, x_next=None):
        fx = torch.einsum("ijk,...k->...ij", self.A + self.A.mT, x)
        fx = fx + torch.einsum("ijl,...l->...ij", self.D, u)
        fu = self.B + torch.einsum("...j,ijl->...il", x, self.D)
        return fx, fu
