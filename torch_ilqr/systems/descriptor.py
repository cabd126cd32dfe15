"""Sparse descriptor-form quadratic systems, E xdot = A x + N(x, x) + F u, y = C x.

For periodic 1-D finite-element models (Burgers): E and A are cyclic tridiagonal, N is a
periodic 3-point stencil bilinear form, so every operation here costs O(n) per sample and no
n x n array is ever formed.  Shapes: n state, m control, p output; x (..., n), u (..., m).

Building blocks:
  ``CyclicTridiagonal``: a batch of periodic tridiagonal matrices as their 3 diagonals
      (..., 3, n), with products, transposes, dense/scipy exports and O(n) solves (LAPACK
      ``gtsv`` per member plus a Sherman–Morrison correction for the two periodic corners).
  ``CyclicFactor``: one such matrix factored once (``gttrf``), for repeated mass solves.
  ``SparseMatrix``: a (p, n) matrix from its nonzeros, for sparse output maps.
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

from torch_ilqr._sparse import SparseMatrix
from torch_ilqr._validation import as_tensor, check_finite, check_shape
from torch_ilqr.systems.base import ControlSystem

LOWER, DIAG, UPPER = 0, 1, 2

# T + Tᵀ of the Burgers convection stencil (see ``DescriptorQuadraticSystem.convection_scale``)
_BURGERS_SYMMETRIC = [[2 / 6, 1 / 6, 0.0], [1 / 6, 0.0, -1 / 6], [0.0, -1 / 6, -2 / 6]]


def _neighbour_views(x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(x_{i-1}, x_i, x_{i+1}) (..., n) each, periodic, from one padded copy of x."""
    xp = torch.cat([x[..., -1:], x, x[..., :1]], dim=-1)
    n = x.shape[-1]
    return xp[..., :n], x, xp[..., 2:]


def _to_numpy(t: Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()


def _corner_split(diagonals: np.ndarray):
    """Sherman–Morrison split of one cyclic tridiagonal matrix (3, n): T_cyc = T + w vᵀ.

    T is tridiagonal (no corners) with T[0, 0] -= γ and T[n-1, n-1] -= α β / γ, where
    β = T_cyc[0, n-1], α = T_cyc[n-1, 0], γ = -T_cyc[0, 0] (or -1 if that is 0);
    w = γ e_0 + α e_{n-1}, v = e_0 + (β / γ) e_{n-1}.  Returns (dl, d, du, w, ratio = β / γ).
    """
    lower, diag, upper = diagonals
    beta, alpha = lower[0], upper[-1]
    gamma = -diag[0] if diag[0] != 0 else -1.0
    d = diag.copy()
    d[0] -= gamma
    d[-1] -= alpha * beta / gamma
    w = np.zeros_like(diag)
    w[0], w[-1] = gamma, alpha
    return lower[1:].copy(), d, upper[:-1].copy(), w, beta / gamma


def _woodbury(sol: np.ndarray, ratio) -> np.ndarray:
    """x = y - z (vᵀy) / (1 + vᵀz) from sol = [y | z] (n, k+1) = T⁻¹ [b | w]."""
    y, z = sol[:, :-1], sol[:, -1:]
    vy = y[0] + ratio * y[-1]
    vz = z[0, 0] + ratio * z[-1, 0]
    return y - z * (vy / (1.0 + vz))


def _solve_one(diagonals: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """T_cyc⁻¹ rhs for one matrix (3, n) and rhs (n, k); NaN if T_cyc is singular."""
    dl, d, du, w, ratio = _corner_split(diagonals)
    (gtsv,) = scipy.linalg.get_lapack_funcs(("gtsv",), (d, rhs))
    b = np.concatenate([rhs, w[:, None]], axis=1)
    *_, sol, info = gtsv(dl, d, du, b, overwrite_dl=1, overwrite_d=1, overwrite_du=1,
                         overwrite_b=1)
    if info != 0:
        return np.full_like(rhs, np.nan)
    return _woodbury(sol, ratio)


class CyclicTridiagonal:
    """A batch of periodic tridiagonal matrices T, (T v)_i = l_i v_{i-1} + d_i v_i + u_i v_{i+1}.

    ``diagonals`` (..., 3, n) holds [l, d, u] (indices mod n, so l_0 is T[0, n-1] and u_{n-1}
    is T[n-1, 0]); the leading dims are the batch (none for a single matrix).  n >= 3.
    """

    def __init__(self, diagonals: Tensor):
        if diagonals.ndim < 2 or diagonals.shape[-2] != 3 or diagonals.shape[-1] < 3:
            raise ValueError(f"diagonals must have shape (..., 3, n) with n >= 3, got "
                             f"{tuple(diagonals.shape)}")
        self.diagonals = diagonals

    @property
    def n(self) -> int:
        return self.diagonals.shape[-1]

    @property
    def batch_shape(self) -> torch.Size:
        return self.diagonals.shape[:-2]

    def __add__(self, other: CyclicTridiagonal) -> CyclicTridiagonal:
        return CyclicTridiagonal(self.diagonals + other.diagonals)

    def __sub__(self, other: CyclicTridiagonal) -> CyclicTridiagonal:
        return CyclicTridiagonal(self.diagonals - other.diagonals)

    def __mul__(self, scale: float) -> CyclicTridiagonal:
        return CyclicTridiagonal(self.diagonals * scale)

    __rmul__ = __mul__

    def matvec(self, v: Tensor) -> Tensor:
        """T v (..., n); v (..., n) broadcasts against the batch."""
        prev, here, nxt = _neighbour_views(v)
        lo, d, up = self.diagonals.unbind(-2)
        return lo * prev + d * here + up * nxt

    def transpose(self) -> CyclicTridiagonal:
        """Tᵀ: its l_i = u_{i-1}, u_i = l_{i+1}."""
        lo, d, up = self.diagonals.unbind(-2)
        return CyclicTridiagonal(torch.stack(
            [torch.roll(up, 1, dims=-1), d, torch.roll(lo, -1, dims=-1)], dim=-2))

    def abs_row_sum_max(self) -> Tensor:
        """‖T‖∞ (batch shape)."""
        return self.diagonals.abs().sum(-2).amax(-1)

    def inverse_norm_bound(self) -> Tensor:
        """Varah's bound ‖T⁻¹‖∞ <= 1 / min_i (|d_i| − |l_i| − |u_i|) (batch shape); inf if T
        is not strictly diagonally dominant."""
        lo, d, up = self.diagonals.abs().unbind(-2)
        margin = (d - lo - up).amin(-1)
        return torch.where(margin > 0, 1.0 / margin, torch.full_like(margin, float("inf")))

    def dense(self) -> Tensor:
        """T (..., n, n); O(n²) memory, for tests and small n."""
        n = self.n
        i = torch.arange(n, device=self.diagonals.device)
        out = self.diagonals.new_zeros(*self.batch_shape, n, n)
        for k, s in enumerate((-1, 0, 1)):
            out[..., i, (i + s) % n] = self.diagonals[..., k, :]
        return out

    def to_scipy(self) -> scipy.sparse.csr_matrix:
        """The single (unbatched) matrix as scipy CSR (n, n), O(n)."""
        if self.batch_shape:
            raise ValueError(f"to_scipy needs one matrix, got batch shape "
                             f"{tuple(self.batch_shape)}")
        n = self.n
        lo, d, up = _to_numpy(self.diagonals)
        i = np.arange(n)
        rows = np.concatenate([i, i, i])
        cols = np.concatenate([(i - 1) % n, i, (i + 1) % n])
        return scipy.sparse.csr_matrix((np.concatenate([lo, d, up]), (rows, cols)), shape=(n, n))

    def solve(self, rhs: Tensor) -> Tensor:
        """T⁻¹ rhs (*batch, n, k) for rhs (*batch, n, k), or (n, k) shared by every member
        (never expanded).  A singular member gives NaN.  O(n k) per member."""
        n, batch = self.n, tuple(self.batch_shape)
        shared = rhs.ndim == 2
        if rhs.shape[-2] != n or not (shared or tuple(rhs.shape[:-2]) == batch):
            raise ValueError(f"rhs must have shape (*{batch}, {n}, k) or ({n}, k), got "
                             f"{tuple(rhs.shape)}")
        D = _to_numpy(self.diagonals).reshape(-1, 3, n)
        R = _to_numpy(rhs).reshape(-1, n, rhs.shape[-1])
        out = np.empty((D.shape[0], n, rhs.shape[-1]), dtype=R.dtype)
        for b in range(D.shape[0]):
            out[b] = _solve_one(D[b], R[0 if shared else b])
        return torch.from_numpy(out).reshape(*batch, n, rhs.shape[-1]).to(rhs.device)

    def solve_vec(self, b: Tensor) -> Tensor:
        """T⁻¹ b for b (*batch, n)."""
        return self.solve(b.unsqueeze(-1)).squeeze(-1)


class CyclicFactor:
    """One cyclic tridiagonal matrix (3, n) factored once (LAPACK gttrf) for repeated solves."""

    def __init__(self, diagonals: np.ndarray):
        dl, d, du, w, self._ratio = _corner_split(np.asarray(diagonals, dtype=np.float64))
        gttrf, self._gttrs = scipy.linalg.get_lapack_funcs(("gttrf", "gttrs"), (d,))
        *self._lu, info = gttrf(dl, d, du)
        if info != 0:
            raise ValueError("the matrix to factor is singular")
        self._z = self._raw(w[:, None])

    def _raw(self, b: np.ndarray) -> np.ndarray:
        x, info = self._gttrs(*self._lu, b)
        assert info == 0
        return x

    def solve(self, b: np.ndarray) -> np.ndarray:
        """T_cyc⁻¹ b for b (n, k) float64."""
        return _woodbury(np.concatenate([self._raw(b), self._z], axis=1), self._ratio)


def _diagonals(value, name: str, n: int | None, dtype, device) -> Tensor:
    t = as_tensor(value, name, dtype=dtype, device=device)
    check_shape(t, name, (3, n))
    check_finite(t, name)
    if t.shape[1] < 3:
        raise ValueError(f"{name} must have shape (3, n) with n >= 3, got {tuple(t.shape)}")
    return t


class DescriptorQuadraticSystem(ControlSystem):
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
        if t.ndim < 1 or t.shape[-1] != dim:
            raise ValueError(f"{name} must have shape (..., {dim}), got {tuple(t.shape)}")
        if t.dtype != self.F.dtype or t.device != self.F.device:
            raise ValueError(
                f"{name} is {t.dtype} on {t.device} but the system is {self.F.dtype} on "
                f"{self.F.device}; convert {name} or call system.to(...)")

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
        flat = _to_numpy(v.reshape(-1, self.state_dim)).T  # (n, batch)
        out = self._mass().solve(np.asarray(flat, dtype=np.float64))
        return torch.from_numpy(np.ascontiguousarray(out.T)).to(v).reshape(v.shape)

    def apply_mass_inverse_columns(self, V: Tensor) -> Tensor:
        """E⁻¹ V (n, k) for V (n, k)."""
        return self.apply_mass_inverse(V.mT.contiguous()).mT

    def _mass(self) -> CyclicFactor:
        key = (self.E_diagonals.data_ptr(), self.E_diagonals._version, self.E_diagonals.dtype)
        if self._mass_factor is None or self._mass_factor[1] != key:
            self._mass_factor = (CyclicFactor(_to_numpy(self.E_diagonals.double())), key)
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


class BackwardEulerLinearization:
    """Backward-Euler step Jacobians of a descriptor system, matrix-free:
    A_k = S_k⁻¹ E (n, n) and B_k = S_k⁻¹ G (n, m) with S_k = E − dt J_k cyclic tridiagonal.

    ``newton`` S (..., 3, n) (one per step/member), ``mass`` E (3, n), ``input`` G = dt F
    (n, m).  Applying A_k, B_k or their transposes costs O(n) per vector (one banded solve);
    ``dense`` forms them all in O(n²) per step by banded solves with n + m right-hand sides
    (never a dense LU), for the Riccati sweep at moderate n.
    """

    def __init__(self, newton: CyclicTridiagonal, mass: CyclicTridiagonal, input_matrix: Tensor):
        self.newton, self.mass, self.input = newton, mass, input_matrix

    def apply_A(self, v: Tensor) -> Tensor:
        """A_k v (..., n) for v (..., n) with the batch of ``newton``."""
        return self.newton.solve_vec(self.mass.matvec(v))

    def apply_B(self, w: Tensor) -> Tensor:
        """B_k w (..., n) for w (..., m)."""
        return self.newton.solve_vec(w @ self.input.mT)

    def apply_A_transpose(self, v: Tensor) -> Tensor:
        """A_kᵀ v = Eᵀ S_k⁻ᵀ v (..., n)."""
        return self.mass.transpose().matvec(self.newton.transpose().solve_vec(v))

    def apply_B_transpose(self, v: Tensor) -> Tensor:
        """B_kᵀ v = Gᵀ S_k⁻ᵀ v (..., m)."""
        return self.newton.transpose().solve_vec(v) @ self.input

    def dense(self) -> tuple[Tensor, Tensor]:
        """(A (..., n, n), B (..., n, m)), one banded solve of [E | G] per step."""
        n = self.newton.n
        AB = self.newton.solve(torch.cat([self.mass.dense(), self.input], dim=-1))
        return AB[..., :n], AB[..., n:]


def _abs_max(v: Tensor) -> Tensor:
    """max|v| over the last dim, as max(max v, −min v): two reductions, no temporary (NaN
    propagates)."""
    return torch.maximum(v.amax(-1), v.amin(-1).neg_())


def _solve_cyclic_destroying(lo: np.ndarray, d: np.ndarray, up: np.ndarray, rhs: np.ndarray,
                             work: np.ndarray, out: Tensor) -> bool:
    """out = T⁻¹ rhs for one cyclic tridiagonal T = [lo, d, up] (n,) each, float64; lo, d, up
    are overwritten (LAPACK gtsv in place), ``work`` is (2, n) C-contiguous scratch, ``out``
    an (n,) tensor.  The Sherman–Morrison split of ``_corner_split``, without copies.
    Returns False (out = NaN) when T is singular."""
    beta, alpha = float(lo[0]), float(up[-1])
    gamma = -float(d[0]) if d[0] != 0 else -1.0
    d[0] -= gamma
    d[-1] -= alpha * beta / gamma
    work[0] = rhs
    work[1] = 0.0
    work[1, 0], work[1, -1] = gamma, alpha
    (gtsv,) = scipy.linalg.get_lapack_funcs(("gtsv",), (d,))
    *_, sol, info = gtsv(lo[1:], d, up[:-1], work.T, overwrite_dl=1, overwrite_d=1,
                         overwrite_du=1, overwrite_b=1)
    if info != 0:
        out.fill_(float("nan"))
        return False
    y, z = sol[:, 0], sol[:, 1]
    ratio = beta / gamma
    factor = (y[0] + ratio * y[-1]) / (1.0 + z[0] + ratio * z[-1])
    if out.device.type == "cpu":
        torch.add(torch.from_numpy(y), torch.from_numpy(z), alpha=-float(factor), out=out)
    else:
        out.copy_(torch.from_numpy(y - factor * z))
    return True


class BackwardEulerNewton:
    """Newton's method for one backward-Euler step of a descriptor system, O(n) per member:
    R(y) = (E − dt A) y − dt N(y, y) − (E x + dt F u) = 0, Newton matrices
    S(y) = E − dt (A + J_N(y)) cyclic tridiagonal.

    Built by ``DescriptorQuadraticSystem.backward_euler_newton(dt, batch)``; it holds E − dt A,
    ‖E⁻¹‖∞'s bound and work buffers for ``batch`` members (y is kept in a periodically padded
    buffer, so neighbours are views, and R, S are formed in place: for Burgers' stencil from
    one difference and one sum).  ``solve`` runs the iteration (see its docstring).
    """

    def __init__(self, form: DescriptorQuadraticSystem, dt: float, batch: int):
        self.form, self.dt, self.batch = form, float(dt), int(batch)
        n, like = form.state_dim, form.F
        self.M = (form.mass_matrix - dt * form.linear_part).diagonals.contiguous()
        self.lam = form.convection_scale()
        Mc = self.M.double().cpu()
        const = bool((Mc == Mc[:, :1]).all()) and float(Mc[0, 0]) == float(Mc[2, 0])
        self._scalar = (float(Mc[0, 0]), float(Mc[1, 0])) if const else None
        self.mass_bound = float(form.mass_matrix.inverse_norm_bound())
        self.A_norm = float(form.linear_part.abs_row_sum_max())
        self.stencil_norm = float((form.stencil + form.stencil.mT).abs().sum())
        self._pad = [like.new_empty(batch, n + 2) for _ in range(2)]
        self._R = [like.new_empty(batch, n) for _ in range(2)]
        self._S = [like.new_empty(batch, 3, n) for _ in range(2)]
        self._tmp = like.new_empty(2, batch, min(n, self.chunk))
        self._c0 = like.new_empty(batch, n)
        self._Ft = form.F.mT.contiguous()
        self._delta = like.new_empty(batch, n)
        self._work = np.empty((2, n))

    # elementwise work runs in chunks of this many entries, so that its ~10 operands stay in
    # cache at large n (one pass over memory instead of one per operation)
    chunk = 1 << 14

    def _halo(self, which: int) -> None:
        P, n = self._pad[which], self.form.state_dim
        P[:, 0], P[:, -1] = P[:, n], P[:, 1]

    def _evaluate(self, which: int, c0: Tensor) -> None:
        """R and S at the interior of pad[which] into R[which], S[which]."""
        self._halo(which)
        P, R, S = self._pad[which], self._R[which], self._S[which]
        n = self.form.state_dim
        if self.lam is None:
            here = P[:, 1:n + 1]
            R.copy_(CyclicTridiagonal(self.M).matvec(here))
            R.sub_(self.form.generic_stencil_form(here), alpha=self.dt).sub_(c0)
            S.copy_(self.M - self.dt * self.form.generic_stencil_jacobian(here).diagonals)
            return
        k = self.dt * self.lam / 6.0
        for i in range(0, n, self.chunk):
            j = min(i + self.chunk, n)
            prev, here, nxt = P[:, i:j], P[:, i + 1:j + 1], P[:, i + 2:j + 2]
            if self._scalar is not None:  # E − dt A = tridiag(ml, md, ml), constant
                self._evaluate_scalar(prev, here, nxt, R[:, i:j], S[:, :, i:j], c0[:, i:j], k,
                                      j - i)
                continue
            Ml, Md, Mu = self.M[:, i:j].unbind(0)
            Sl, Sd, Su = S[:, :, i:j].unbind(1)
            Rc = R[:, i:j]
            diff, total = self._tmp[:, :, :j - i].unbind(0)
            torch.sub(prev, nxt, out=diff)
            torch.add(prev, here, out=total).add_(nxt)
            torch.mul(Md, here, out=Rc)
            Rc.addcmul_(Ml, prev).addcmul_(Mu, nxt).addcmul_(diff, total, value=-k)
            Rc.sub_(c0[:, i:j])
            torch.add(Md, diff, alpha=-k, out=Sd)
            torch.add(Ml, total, alpha=-k, out=Sl).add_(diff, alpha=-k)
            torch.add(Mu, diff, alpha=-k, out=Su).add_(total, alpha=k)

    def _evaluate_scalar(self, prev, here, nxt, R, S, c0, k, width) -> None:
        """One chunk of R, S when E − dt A has constant diagonals ml, md, ml: with
        d = prev − nxt, s = prev + here + nxt, t = ml − k d:
        R = (md − ml) here + s t − c0, S = [t − k s, t + (md − ml), t + k s]."""
        ml, md = self._scalar
        diff, total = self._tmp[:, :, :width].unbind(0)
        Sl, Sd, Su = S.unbind(1)
        torch.sub(prev, nxt, out=diff)
        torch.add(prev, here, out=total).add_(nxt)
        t = diff.mul_(-k).add_(ml)
        torch.mul(total, t, out=R).add_(here, alpha=md - ml).sub_(c0)
        torch.add(t, md - ml, out=Sd)
        torch.add(t, total, alpha=-k, out=Sl)
        torch.add(t, total, alpha=k, out=Su)

    def _constant(self, x: Tensor, u: Tensor) -> Tensor:
        """c0 = E x + dt F u (batch, n), x written to pad[1] (scratch) for its neighbours."""
        n, E = self.form.state_dim, self.form.E_diagonals
        P, c0 = self._pad[1], self._c0
        P[:, 1:n + 1] = x
        self._halo(1)
        for i in range(0, n, self.chunk):
            j = min(i + self.chunk, n)
            c = c0[:, i:j]
            torch.mul(E[1, i:j], P[:, i + 1:j + 1], out=c)
            c.addcmul_(E[0, i:j], P[:, i:j]).addcmul_(E[2, i:j], P[:, i + 2:j + 2])
        return c0.addmm_(u, self._Ft, alpha=self.dt)

    def solve(self, x: Tensor, u: Tensor, guess: Tensor | None, newton_tol: float,
              max_iter: int, out: Tensor | None = None) -> tuple[Tensor, int]:
        """y (batch, n) with R(y) = 0 from x (batch, n), u (batch, m), and the iterations run;
        y is written to ``out`` (batch, n) when given.

        Tolerance: tol = max(newton_tol, floor) (1 + max|x|), floor = eps dt ‖E⁻¹‖∞
        (‖A‖∞ + Σ|T + Tᵀ| max|x|), the rounding level of r = E⁻¹R (‖E⁻¹‖∞ by Varah's bound).
        A member has converged when
          (a) its residual is certified small, ‖E⁻¹‖∞ max|R(y)| <= tol (so max|r| <= tol; this
              lets an exact ``guess`` pass with no solve), or
          (b) after a full Newton step y ← y − δ its increment is small: max|δ| <= tol, or
              θ/(1 − θ) max|δ| <= tol with θ = max|δ| / max|δ_prev| < 1 the observed rate
              (the remaining error's estimate of Hairer & Wanner, §IV.8); no residual is
              formed after that step.
        A step that does not reduce max|R| is rejected and its length halved (its δ is kept;
        the length doubles again, up to 1, after each accepted step).  After ``max_iter``
        iterations a member that has not converged keeps its y if max|E⁻¹R(y)| <= 10 tol
        (one mass solve, only then) and gets NaN otherwise; a non-finite member gets NaN.
        """
        form, dt = self.form, self.dt
        n = form.state_dim
        c0 = self._constant(x, u)
        xmax = _abs_max(x)
        eps = torch.finfo(x.dtype).eps
        floor = eps * dt * self.mass_bound * (self.A_norm + self.stencil_norm * xmax)
        tol = torch.clamp(floor, min=newton_tol) * (1.0 + xmax)
        cur, trial = 0, 1
        self._pad[cur][:, 1:n + 1] = x if guess is None else guess
        self._evaluate(cur, c0)
        Rmax = _abs_max(self._R[cur])
        done = self.mass_bound * Rmax <= tol
        alive = torch.isfinite(Rmax)
        length = torch.ones_like(Rmax)
        dmax = torch.full_like(Rmax, float("inf"))
        prev = torch.full_like(Rmax, float("inf"))
        fresh = torch.zeros_like(done)  # members whose δ is the Newton step at their y
        delta = self._delta
        its = 0
        for _ in range(max_iter):
            active = ~done & alive
            if not bool(active.any()):
                break
            its += 1
            R, S = self._R[cur], self._S[cur]
            for b in torch.nonzero(active & ~fresh).flatten().tolist():
                Sb = S[b].numpy() if S.device.type == "cpu" else S[b].cpu().numpy()
                ok = _solve_cyclic_destroying(Sb[0], Sb[1], Sb[2], R[b].cpu().numpy(),
                                              self._work, delta[b])
                alive[b] = ok
            new = active & ~fresh
            dmax_new = _abs_max(delta)
            dmax = torch.where(new, dmax_new, dmax)
            theta = torch.where(torch.isfinite(prev), dmax / prev, torch.inf)
            conv = active & alive & ((dmax <= tol) | ((theta < 1) & (theta / (1 - theta) * dmax
                                                                     <= tol)))
            fresh = fresh | new
            Y = self._pad[cur][:, 1:n + 1]
            if bool(conv.any()):
                if bool(conv.all()):
                    Y.sub_(delta)
                else:
                    Y.sub_(delta * conv.unsqueeze(-1))
                done = done | conv
            step = active & alive & ~conv
            if not bool(step.any()):
                continue
            Yt = self._pad[trial][:, 1:n + 1]
            torch.addcmul(Y, length.unsqueeze(-1), delta, value=-1.0, out=Yt)
            self._evaluate(trial, c0)
            Rmax_t = _abs_max(self._R[trial])
            better = step & (Rmax_t < Rmax)
            if bool((better == step).all()) and bool(step.all()):
                cur, trial = trial, cur
            elif bool(better.any()):
                idx = torch.nonzero(better).flatten()
                for bufs in (self._pad, self._R, self._S):
                    bufs[cur][idx] = bufs[trial][idx]
            full = length == 1
            prev = torch.where(better, torch.where(full, dmax, torch.inf), prev)
            prev = torch.where(step & ~better, torch.inf, prev)
            Rmax = torch.where(better, Rmax_t, Rmax)
            fresh = fresh & ~better
            length = torch.where(better, (2 * length).clamp(max=1.0),
                                 torch.where(step, 0.5 * length, length))
            done = done | (better & (self.mass_bound * Rmax <= tol))
        y = self._pad[cur][:, 1:n + 1]
        y = y.clone() if out is None else out.copy_(y)
        left = ~done & alive
        if bool(left.any()):
            r = form.apply_mass_inverse(self._R[cur][left]).abs().amax(-1)
            rescued = torch.zeros_like(done)
            rescued[left] = r <= 10.0 * tol[left]
            done = done | rescued
        if not bool((done & alive).all()):
            y[~(done & alive)] = float("nan")
        return y, its
