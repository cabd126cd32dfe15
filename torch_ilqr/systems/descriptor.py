"""Sparse descriptor-form quadratic systems, E xdot = A x + N(x, x) + F u, y = C x.

For periodic 1-D finite-element models (Burgers): E and A are cyclic tridiagonal, N is a
periodic 3-point stencil bilinear form, so every operation here costs O(n) per sample and no
n x n array is ever formed.  Shapes: n state, m control, p output; x (..., n), u (..., m).

Building blocks (``systems/cyclic.py``: ``CyclicTridiagonal``, a batch of periodic tridiagonal
matrices with O(n) solves, and ``CyclicFactor``; ``_sparse.SparseMatrix`` for sparse output
maps; ``systems/backward_euler.py``: the implicit steps):
  ``DescriptorQuadraticSystem``: the model, with ``rhs``, ``apply_mass_inverse``, ``forward``
      (= E⁻¹ rhs, so explicit Euler/RK4 work through the ControlSystem interface) and the
      hooks that ``DiscretizedSystem`` uses for O(n) backward-Euler steps
      (``descriptor_form``, ``mass_matrix``, ``rhs_jacobian``).

Backward-Euler steps go through ``BackwardEulerNewton`` (``backward_euler_newton``): residual and
Newton matrices formed in place in preallocated buffers (Burgers' convection in closed form),
gtsv in place per member, and a Newton-increment convergence test, so no mass solve runs per
iteration.

The LAPACK solves run in numpy on the CPU (tensors on another device are copied there and
back).  They loop over batch members in Python.  A batch-vectorised cyclic Thomas sweep in
torch would be sequential in n: about 8 small torch ops per row at a few µs each, i.e. seconds
per solve at n = 1e5, against about 2.5 ms for one member's gtsv (2 right-hand sides) measured
on one core; so the per-member loop stays (its Python overhead is one call per member).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import torch
from torch import Tensor

from torch_ilqr._internal.sparse import SparseMatrix
from torch_ilqr._internal.validation import (
    as_tensor,
    check_finite,
    check_input,
    check_shape,
    to_numpy,
)
from torch_ilqr.systems.backward_euler import BackwardEulerLinearization, BackwardEulerNewton
from torch_ilqr.systems.base import DescriptorModel
from torch_ilqr.systems.cyclic import (
    CyclicFactor,
    CyclicTridiagonal,
    _neighbour_views,
)

__all__ = ["BackwardEulerLinearization", "BackwardEulerNewton", "CyclicFactor",
           "CyclicTridiagonal", "DescriptorQuadraticSystem", "SparseMatrix"]

# T + Tᵀ of the Burgers convection stencil (see ``DescriptorQuadraticSystem.convection_scale``)
_BURGERS_SYMMETRIC = [[2 / 6, 1 / 6, 0.0], [1 / 6, 0.0, -1 / 6], [0.0, -1 / 6, -2 / 6]]


def _diagonals(value, name: str, n: int | None, dtype, device) -> Tensor:
    t = as_tensor(value, name, dtype=dtype, device=device)
    check_shape(t, name, (3, n))
    check_finite(t, name)
    if t.shape[1] < 3:
        raise ValueError(f"{name} must have shape (3, n) with n >= 3, got {tuple(t.shape)}")
    return t


class DescriptorQuadraticSystem(DescriptorModel):
    """E xdot = A x + N(x, x) + F u,  y = C x, all operations O(n) per sample.

    Args:
        E_diagonals, A_diagonals: (3, n) cyclic diagonals [l, d, u] of E (invertible) and A
            (see ``CyclicTridiagonal``).
        stencil: T (3, 3), N(x, y)_i = Σ_{s,t ∈ {-1,0,1}} T[s+1, t+1] x_{i+s} y_{i+t} (mod n).
        F: (n, m) dense input matrix.
        C: None (the identity, kept implicit: no n x n buffer), a dense (p, n) array/tensor or
            a scipy.sparse (p, n) matrix (stored as a ``SparseMatrix``).

    Attributes: buffers ``E_diagonals``, ``A_diagonals`` (3, n), ``stencil`` (3, 3), ``F``
    (n, m); ``C_matrix`` (a (p, n) buffer, a SparseMatrix, or None); properties ``E`` and
    ``A_sparse`` (scipy CSR (n, n), built in O(n) on access) and ``output_dim``.
    """

    analytic_jacobians = True
    is_descriptor = True

    def __init__(self, E_diagonals, A_diagonals, stencil, F, C=None, *, dtype=torch.float64,
                 device=None):
        E = _diagonals(E_diagonals, "E_diagonals", None, dtype, device)
        n = E.shape[1]
        A = _diagonals(A_diagonals, "A_diagonals", n, dtype, device)
        T = as_tensor(stencil, "stencil", dtype=dtype, device=device)
        check_shape(T, "stencil", (3, 3))
        check_finite(T, "stencil")
        F = as_tensor(F, "F", dtype=dtype, device=device)
        check_shape(F, "F", (n, None))
        check_finite(F, "F")
        super().__init__(n, F.shape[1])
        for name, value in (("E_diagonals", E), ("A_diagonals", A), ("stencil", T), ("F", F)):
            self.register_buffer(name, value)
        self._set_output(C)
        self._mass_factor = None  # (CyclicFactor, version key), built on the first mass solve
        self._convection = None  # (Burgers scale or None, stencil version key)
        self._newton = None  # (BackwardEulerNewton, key), see backward_euler_newton

    def _set_output(self, C) -> None:
        n = self.state_dim
        self.C_matrix = None
        if C is None:
            self.output_dim = n
        elif scipy.sparse.issparse(C):
            if C.shape[1] != n:
                raise ValueError(f"C must have shape (p, {n}), got {C.shape}")
            self.C_matrix = SparseMatrix.from_scipy(C, dtype=self.F.dtype, device=self.F.device)
            self.output_dim = C.shape[0]
        else:
            C = as_tensor(C, "C", dtype=self.F.dtype, device=self.F.device)
            check_shape(C, "C", (None, n))
            check_finite(C, "C")
            self.register_buffer("C_matrix", C)
            self.output_dim = C.shape[0]

    # -- sparse exports ------------------------------------------------------------------
    @property
    def mass_matrix(self) -> CyclicTridiagonal:
        return CyclicTridiagonal(self.E_diagonals)

    @property
    def linear_part(self) -> CyclicTridiagonal:
        return CyclicTridiagonal(self.A_diagonals)

    @property
    def E(self) -> scipy.sparse.csr_matrix:
        """E as scipy CSR (n, n)."""
        return self.mass_matrix.to_scipy()

    @property
    def A_sparse(self) -> scipy.sparse.csr_matrix:
        """A (of the descriptor form, not E⁻¹A) as scipy CSR (n, n)."""
        return self.linear_part.to_scipy()

    def descriptor_form(self) -> DescriptorQuadraticSystem:
        """The hook ``DiscretizedSystem`` looks for: the descriptor model to step (self)."""
        return self

    # -- evaluation ----------------------------------------------------------------------
    def check_input(self, t: Tensor, name: str, dim: int) -> None:
        check_input(t, name, dim, self.F)

    def convection_scale(self) -> float | None:
        """λ when the stencil's bilinear form is λ times the Burgers one, else None.

        N(x, x) depends on the stencil T only through T + Tᵀ; the Burgers convection
        (``burgers.CONVECTION_STENCIL``) has T + Tᵀ = [[2, 1, 0], [1, 0, -1], [0, -1, -2]] / 6, so
        N_i = -(x_{i+1} - x_{i-1})(x_{i-1} + x_i + x_{i+1}) / 6.  Detected to rounding
        (8 eps max|T + Tᵀ|), cached per stencil version."""
        T = self.stencil
        key = (T.data_ptr(), T._version, T.dtype, T.device)
        if self._convection is None or self._convection[1] != key:
            S = (T + T.mT).double().cpu()
            ref = torch.tensor(_BURGERS_SYMMETRIC, dtype=torch.float64)
            lam = float(S[0, 0] / ref[0, 0])
            close = (S - lam * ref).abs().max() <= 8 * torch.finfo(torch.float64).eps \
                * S.abs().max()
            self._convection = (lam if bool(close) and lam != 0 else None, key)
        return self._convection[0]

    def stencil_form(self, x: Tensor) -> Tensor:
        """N(x, x) (..., n); the closed form when the stencil is (a multiple of) Burgers'."""
        lam = self.convection_scale()
        if lam is None:
            return self.generic_stencil_form(x)
        prev, here, nxt = _neighbour_views(x)
        diff = prev - nxt
        return diff.mul_(prev + here + nxt).mul_(lam / 6.0)

    def generic_stencil_form(self, x: Tensor) -> Tensor:
        """N(x, x) (..., n) from the 3 x 3 stencil, for any stencil."""
        X = _neighbour_views(x)
        T = self.stencil
        out = 0
        for s in range(3):
            inner = T[s, 0] * X[0] + T[s, 1] * X[1] + T[s, 2] * X[2]
            out = out + X[s] * inner
        return out

    def stencil_jacobian(self, x: Tensor) -> CyclicTridiagonal:
        """∂N(x, x)/∂x (..., 3, n); for Burgers' stencil from d = x_{i-1} - x_{i+1} and
        s = x_{i-1} + x_i + x_{i+1}: λ [(s + d), d, (d - s)] / 6."""
        lam = self.convection_scale()
        if lam is None:
            return self.generic_stencil_jacobian(x)
        prev, here, nxt = _neighbour_views(x)
        out = x.new_empty(*x.shape[:-1], 3, x.shape[-1])
        lo, d, up = out.unbind(-2)
        k = lam / 6.0
        torch.sub(prev, nxt, out=d)
        torch.add(prev, here, out=up).add_(nxt)          # up holds s for now
        torch.add(up, d, out=lo).mul_(k)                 # λ (s + d) / 6
        up.sub_(d).mul_(-k)                              # λ (d - s) / 6
        d.mul_(k)
        return CyclicTridiagonal(out)

    def generic_stencil_jacobian(self, x: Tensor) -> CyclicTridiagonal:
        """∂N(x, x)/∂x (..., 3, n): row i has d_s[i] = Σ_t (T + Tᵀ)[s, t] x_{i+t} at column i+s."""
        X = _neighbour_views(x)
        S = self.stencil + self.stencil.mT
        return CyclicTridiagonal(torch.stack(
            [S[s, 0] * X[0] + S[s, 1] * X[1] + S[s, 2] * X[2] for s in range(3)], dim=-2))

    def rhs_jacobian(self, x: Tensor) -> CyclicTridiagonal:
        """∂(A x + N(x, x))/∂x = A + J_N(x), (..., 3, n)."""
        return self.linear_part + self.stencil_jacobian(x)

    def rhs(self, x: Tensor, u: Tensor) -> Tensor:
        """A x + N(x, x) + F u (..., n) from x (..., n), u (..., m); leading dims broadcast."""
        self.check_input(x, "x", self.state_dim)
        self.check_input(u, "u", self.control_dim)
        return self.linear_part.matvec(x) + self.stencil_form(x) + u @ self.F.mT

    def apply_mass_inverse(self, v: Tensor) -> Tensor:
        """E⁻¹ v (..., n) for v (..., n): one cyclic tridiagonal solve with all samples as
        right-hand sides, E factored once and cached.  O(n) per sample."""
        flat = to_numpy(v.reshape(-1, self.state_dim)).T  # (n, batch)
        out = self._mass().solve(np.asarray(flat, dtype=np.float64))
        return torch.from_numpy(np.ascontiguousarray(out.T)).to(v).reshape(v.shape)

    def apply_mass_inverse_columns(self, V: Tensor) -> Tensor:
        """E⁻¹ V (n, k) for V (n, k)."""
        return self.apply_mass_inverse(V.mT.contiguous()).mT

    def _mass(self) -> CyclicFactor:
        key = (self.E_diagonals.data_ptr(), self.E_diagonals._version, self.E_diagonals.dtype)
        if self._mass_factor is None or self._mass_factor[1] != key:
            self._mass_factor = (CyclicFactor(to_numpy(self.E_diagonals.double())), key)
        return self._mass_factor[0]

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        """xdot = E⁻¹ (A x + N(x, x) + F u) (..., n)."""
        r = self.rhs(x, u)
        return self.apply_mass_inverse(r)

    def jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """f_x = E⁻¹ (A + J_N(x)) (..., n, n) and f_u = E⁻¹ F (..., n, m), dense: O(n²) each,
        by banded solves (for moderate n; large-n code uses ``rhs_jacobian``)."""
        self.check_input(x, "x", self.state_dim)
        self.check_input(u, "u", self.control_dim)
        lead = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        J = self.rhs_jacobian(x).dense()
        fx = self.apply_mass_inverse(J.mT.contiguous()).mT
        fu = self.apply_mass_inverse_columns(self.F)
        n, m = self.state_dim, self.control_dim
        return fx.expand(*lead, n, n), fu.expand(*lead, n, m)

    def backward_euler_newton(self, dt: float, batch: int) -> BackwardEulerNewton:
        """The Newton solver of backward-Euler steps for ``batch`` members (cached: rebuilt
        when dt, batch or a buffer changes)."""
        key = (float(dt), int(batch)) + tuple(
            (t.data_ptr(), t._version, t.dtype, t.device)
            for t in (self.E_diagonals, self.A_diagonals, self.stencil, self.F))
        if self._newton is None or self._newton[1] != key:
            self._newton = (BackwardEulerNewton(self, dt, batch), key)
        return self._newton[0]

    def backward_euler_linearization(self, x_next: Tensor, dt: float):
        """The Jacobians of the backward-Euler step that ends at x_next (..., n), matrix-free
        (a ``BackwardEulerLinearization`` with Newton matrices E − dt (A + J_N(x_next)))."""
        newton = self.mass_matrix - dt * self.rhs_jacobian(x_next)
        return BackwardEulerLinearization(newton, self.mass_matrix, dt * self.F)

    def output(self, x: Tensor) -> Tensor:
        """y = C x (..., p)."""
        self.check_input(x, "x", self.state_dim)
        if self.C_matrix is None:
            return x
        if isinstance(self.C_matrix, SparseMatrix):
            return self.C_matrix.matvec(x)
        return x @ self.C_matrix.mT

    def project(self, projection, *, biorth_tol: float | None = 1e-8):
        """The ROM for ``projection`` (V, W (n, r); descriptor form when it has ``E``), in
        O(n r²) (``torch_ilqr.systems.descriptor_rom.project_descriptor``)."""
        from torch_ilqr.systems.descriptor_rom import project_descriptor

        return project_descriptor(self, projection, biorth_tol=biorth_tol)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, output_dim={self.output_dim}"
