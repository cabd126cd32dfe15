"""Quadratic-in-state systems, xdot = A x + G (x ⊗ x) + B u, y = C x (thesis eqs. 4.10-4.13).

Shapes: n state, m control, p output, r reduced order; x (..., n), u (..., m).
Kronecker convention of the thesis: x ⊗ x = [x¹x; ...; xⁿx], so the (n, n²) matrix G and the
(n, n, n) tensor G3 = G.reshape(n, n, n) satisfy (G (x ⊗ x))_i = Σ_jk G3[i, j, k] x_j x_k.

The quadratic term is a ``QuadraticTerm`` module: a dense (n, n, n) tensor, its nonzeros
(``SparseQuadraticTerm``, chosen automatically when at most 5 % of G3 is nonzero), or a
structured operator (``PeriodicStencilTerm``, used by Burgers).  No code path here forms the (n, n²)
Kronecker matrix or V ⊗ V; ``kron_matrix()`` exists only as an export for tests.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torch_ilqr._internal.sparse import SPARSE_JACOBIAN_MAX_DENSITY, ColumnPattern
from torch_ilqr._internal.validation import as_tensor, check_finite, check_input, check_shape
from torch_ilqr.systems.base import ControlSystem

# where a dense-only argument gets a sparse matrix: the model classes that stay sparse
SPARSE_MODEL_HINT = ("QuadraticSystem stores A dense (n² entries); for a sparse model use "
                     "torch_ilqr.systems.descriptor.DescriptorQuadraticSystem (cyclic "
                     "tridiagonal E and A, O(n) steps) or Burgers(..., sparse=True), and a "
                     "SparseQuadraticTerm for a sparse G")


def _matrix(value, name: str, expected: tuple, dtype, device) -> Tensor:
    t = as_tensor(value, name, dtype=dtype, device=device)
    check_shape(t, name, expected)
    check_finite(t, name)
    return t


class QuadraticTerm(nn.Module):
    """q(x) = G (x ⊗ x) of an n-state system, with its Jacobian and its projection.

    Subclasses implement ``forward`` (..., n) -> (..., n), ``jacobian`` (..., n) -> (..., n, n)
    = G (x ⊗ I + I ⊗ x), ``project`` and ``dense``.
    """

    def __init__(self, state_dim: int):
        super().__init__()
        self.state_dim = int(state_dim)

    def jacobian(self, x: Tensor) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def jacobian_entries(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor] | None:
        """The Jacobian's entries as (rows (e,), cols (e,), values (..., e)), duplicates
        summed, when a fixed set of positions holds every nonzero; None (the default) when
        the Jacobian is dense in general."""
        return None

    def project(self, V: Tensor, W: Tensor) -> Tensor:  # pragma: no cover - abstract
        """G_r = Wᵀ G (V ⊗ V) as an (r, r, r) tensor.  V, W (n, r)."""
        raise NotImplementedError

    def dense(self) -> Tensor:  # pragma: no cover - abstract
        """G3 (n, n, n), for small-n tests and export."""
        raise NotImplementedError

    def kron_matrix(self) -> Tensor:
        """The thesis's G (n, n²).  Export only: never used by forward or jacobians."""
        n = self.state_dim
        return self.dense().reshape(n, n * n)

    def extra_repr(self) -> str:
        return f"state_dim={self.state_dim}"


class DenseQuadraticTerm(QuadraticTerm):
    """q(x)_i = Σ_jk G3[i, j, k] x_j x_k with a dense buffer ``G3`` (n, n, n).

    Only the part of G3 symmetric in (j, k) affects q; G3 is kept as given.
    """

    def __init__(self, G3: Tensor):
        super().__init__(G3.shape[0])
        self.register_buffer("G3", G3)

    def forward(self, x: Tensor) -> Tensor:
        """q(x) (..., n) = G (x ⊗ x) with G = G3 as (n, n²): one product (no einsum)."""
        n = self.state_dim
        xx = (x.unsqueeze(-1) * x.unsqueeze(-2)).flatten(-2)
        return torch.matmul(xx, self.G3.reshape(n, n * n).mT)

    def jacobian(self, x: Tensor) -> Tensor:
        """∂q/∂x (..., n, n): J_ij = Σ_k (G3[i, j, k] + G3[i, k, j]) x_k, one product."""
        n, G3 = self.state_dim, self.G3
        Gs = (G3 + G3.transpose(1, 2)).reshape(n * n, n)
        return torch.matmul(x, Gs.mT).unflatten(-1, (n, n))

    def project(self, V: Tensor, W: Tensor) -> Tensor:
        t = torch.einsum("ijk,kc->ijc", self.G3, V)  # O(n³ r); never V ⊗ V
        t = torch.einsum("ijc,jb->ibc", t, V)
        return torch.einsum("ia,ibc->abc", W, t)

    def dense(self) -> Tensor:
        return self.G3


class SparseQuadraticTerm(QuadraticTerm):
    """q(x)_i = Σ_l v_l x_{j_l} x_{k_l} over the nonzeros (i_l, j_l, k_l, v_l) of G3.

    ``indices`` (3, nnz) long, ``values`` (nnz,).  Forward and Jacobian cost O(nnz) per sample
    instead of O(n³) (a finite-difference Burgers G has 2n nonzeros of n³); ``from_dense``
    builds it from G3, ``as_quadratic_term`` does so automatically for sparse enough G.
    """

    def __init__(self, indices: Tensor, values: Tensor, state_dim: int):
        super().__init__(state_dim)
        if indices.ndim != 2 or indices.shape[0] != 3 or values.shape != indices.shape[1:]:
            raise ValueError(f"indices must be (3, nnz) and values (nnz,), got "
                             f"{tuple(indices.shape)} and {tuple(values.shape)}")
        n = self.state_dim
        self.register_buffer("indices", indices.long())
        self.register_buffer("values", values)
        i, j, k = self.indices
        # the Jacobian's nonzeros: d q_i / d x_j = v x_k and d q_i / d x_k = v x_j
        self.register_buffer("_jac_index", torch.cat([i * n + j, i * n + k]))
        self.register_buffer("_jac_source", torch.cat([k, j]))

    @classmethod
    def from_dense(cls, G3: Tensor) -> SparseQuadraticTerm:
        idx = G3.nonzero().mT
        return cls(idx, G3[tuple(idx)], G3.shape[0])

    def forward(self, x: Tensor) -> Tensor:
        i, j, k = self.indices
        prod = self.values * x.index_select(-1, j) * x.index_select(-1, k)
        return x.new_zeros(x.shape).index_add_(-1, i, prod)

    def jacobian(self, x: Tensor) -> Tensor:
        n = self.state_dim
        vals = self.values.repeat(2) * x.index_select(-1, self._jac_source)
        J = x.new_zeros(*x.shape[:-1], n * n).index_add_(-1, self._jac_index, vals)
        return J.reshape(*x.shape[:-1], n, n)

    def jacobian_entries(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """d q_i / d x_j = v x_k and d q_i / d x_k = v x_j per nonzero: 2 nnz entries."""
        n = self.state_dim
        vals = self.values.repeat(2) * x.index_select(-1, self._jac_source)
        return self._jac_index // n, self._jac_index % n, vals

    def project(self, V: Tensor, W: Tensor) -> Tensor:
        i, j, k = self.indices
        return torch.einsum("la,l,lb,lc->abc", W[i], self.values, V[j], V[k])

    def dense(self) -> Tensor:
        n = self.state_dim
        G3 = self.values.new_zeros(n, n, n)
        return G3.index_put_(tuple(self.indices), self.values, accumulate=True)

    def extra_repr(self) -> str:
        return f"state_dim={self.state_dim}, nnz={self.values.numel()}"


# a dense G3 with at most this fraction of nonzeros (and n >= SPARSE_MIN_STATES) is stored sparse
SPARSE_MAX_DENSITY = 0.05
SPARSE_MIN_STATES = 16

_SHIFTS = (-1, 0, 1)


def _neighbours(x: Tensor, dim: int) -> Tensor:
    """Stack of x_{i+s}, s = -1, 0, 1, along a new dim 0 (periodic in ``dim``)."""
    return torch.stack([torch.roll(x, -s, dims=dim) for s in _SHIFTS])


class PeriodicStencilTerm(QuadraticTerm):
    """q(x) = L N(x, x) with a periodic 3-point stencil bilinear form N and a dense L (n, n).

    N(x, y)_i = Σ_{s,t ∈ {-1,0,1}} T[s, t] x_{i+s} y_{i+t} (indices mod n), ``stencil`` T (3, 3)
    indexed [s+1, t+1]; ``left`` L (n, n) (Burgers: M⁻¹).  Cost: forward O(n²) (one matvec),
    jacobian O(n²) per sample (L times a cyclic tridiagonal matrix), project O(n² r + n r³).
    """

    def __init__(self, stencil: Tensor, left: Tensor):
        super().__init__(left.shape[0])
        if self.state_dim < 3:
            raise ValueError(f"left must be (n, n) with n >= 3, got {tuple(left.shape)}")
        self.register_buffer("stencil", stencil)
        self.register_buffer("left", left)

    def stencil_form(self, x: Tensor) -> Tensor:
        """N(x, x) (..., n), before the left factor."""
        X = _neighbours(x, -1)  # (3, ..., n)
        return torch.einsum("st,s...i,t...i->...i", self.stencil, X, X)

    def forward(self, x: Tensor) -> Tensor:
        return self.stencil_form(x) @ self.left.mT

    def jacobian(self, x: Tensor) -> Tensor:
        # J_N[i, i+s] = d_s[i] = Σ_t (T + Tᵀ)[s, t] x_{i+t}; column j of L J_N is
        # Σ_s L[:, j-s] d_s[j-s].
        T = self.stencil + self.stencil.mT
        d = torch.einsum("st,t...i->s...i", T, _neighbours(x, -1))
        out = 0
        for k, s in enumerate(_SHIFTS):
            col = torch.roll(d[k], s, dims=-1).unsqueeze(-2)  # (..., 1, n)
            out = out + torch.roll(self.left, s, dims=1) * col
        return out

    def project(self, V: Tensor, W: Tensor) -> Tensor:
        return project_stencil(self.stencil, V, self.left.mT @ W)

    def stencil_dense(self) -> Tensor:
        """N3 (n, n, n) with N(x, y)_i = Σ_jk N3[i, j, k] x_j y_k."""
        n = self.state_dim
        N3 = self.left.new_zeros(n, n, n)
        i = torch.arange(n, device=self.left.device)
        for a, s in enumerate(_SHIFTS):
            for b, t in enumerate(_SHIFTS):
                N3[i, (i + s) % n, (i + t) % n] += self.stencil[a, b]
        return N3

    def dense(self) -> Tensor:
        return torch.einsum("il,ljk->ijk", self.left, self.stencil_dense())


def project_stencil(stencil: Tensor, V: Tensor, W: Tensor, chunk: int = 2**16) -> Tensor:
    """G_r[a, b, c] = Σ_i W[i, a] N(V_b, V_c)_i (r, r, r) for the periodic 3-point bilinear
    form N of ``stencil`` (3, 3) (see ``PeriodicStencilTerm``).  V, W (n, r).

    O(n r³) work and O(chunk r²) memory: rows are summed in chunks, never an (n, r, r) array.
    """
    n, r = V.shape
    Y = _neighbours(V, 0)  # (3, n, r): V[i+s, b]
    Z = torch.einsum("st,tic->sic", stencil, Y)
    out = V.new_zeros(r, r * r)
    for lo in range(0, n, chunk):
        sl = slice(lo, min(lo + chunk, n))
        P = (Y[:, sl, :, None] * Z[:, sl, None, :]).sum(0)  # (rows, r, r)
        out += W[sl].mT @ P.reshape(P.shape[0], r * r)
    return out.reshape(r, r, r)


def as_quadratic_term(G, n: int, *, dtype=None, device=None) -> QuadraticTerm:
    """A QuadraticTerm from G (n, n²), G3 (n, n, n) or a QuadraticTerm (moved to dtype/device)."""
    if isinstance(G, QuadraticTerm):
        if G.state_dim != n:
            raise ValueError(f"G must act on {n} states, got a term with state_dim={G.state_dim}")
        return G.to(dtype=dtype, device=device)
    t = as_tensor(G, "G", dtype=dtype, device=device)
    if t.ndim == 2:
        check_shape(t, "G", (n, n * n))
        t = t.reshape(n, n, n)
    else:
        check_shape(t, "G", (n, n, n))
    check_finite(t, "G")
    if n >= SPARSE_MIN_STATES and int(t.count_nonzero()) <= SPARSE_MAX_DENSITY * t.numel():
        return SparseQuadraticTerm.from_dense(t)
    return DenseQuadraticTerm(t)


class QuadraticSystem(ControlSystem):
    """xdot = A x + G (x ⊗ x) + B u,  y = C x.

    A (n, n), G: (n, n²) matrix, (n, n, n) tensor or ``QuadraticTerm``, B (n, m), C (p, n) or
    None for I.  Attributes ``A``, ``B``, ``C`` are buffers and ``G`` a ``QuadraticTerm``
    submodule, all in ``dtype`` (float64 by default); ``.to(dtype/device)`` moves them all.
    Inputs must have the system's dtype and device: ``forward`` raises a ValueError otherwise
    rather than casting the matrices on every call.
    """

    analytic_jacobians = True
    quadratic_vector_field = True  # f is a polynomial of degree 2 in (x, u)

    def __init__(self, A, G, B, C=None, *, dtype=torch.float64, device=None):
        A = as_tensor(A, "A", dtype=dtype, device=device, sparse_hint=SPARSE_MODEL_HINT)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
            raise ValueError(f"A must be a square (n, n) matrix, got shape {tuple(A.shape)}")
        check_finite(A, "A")
        n = A.shape[0]
        B = _matrix(B, "B", (n, None), dtype, device)
        super().__init__(n, B.shape[1])
        C = torch.eye(n, dtype=A.dtype, device=A.device) if C is None else C
        C = _matrix(C, "C", (None, n), dtype, device)
        self.output_dim = C.shape[0]
        self.register_buffer("A", A)
        self.register_buffer("B", B)
        self.register_buffer("C", C)
        self.G = as_quadratic_term(G, n, dtype=A.dtype, device=A.device)

    def _check_input(self, t: Tensor, name: str, dim: int) -> None:
        check_input(t, name, dim, self.A)

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        """xdot (..., n) from x (..., n), u (..., m); leading dims broadcast."""
        self._check_input(x, "x", self.state_dim)
        self._check_input(u, "u", self.control_dim)
        return x @ self.A.mT + self.G(x) + u @ self.B.mT

    def jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """f_x = A + G (x ⊗ I + I ⊗ x) (..., n, n) and f_u = B expanded to (..., n, m)."""
        self._check_input(x, "x", self.state_dim)
        self._check_input(u, "u", self.control_dim)
        lead = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        fx = self.A + self.G.jacobian(x)
        return fx.expand(*lead, *self.A.shape), self.B.expand(*lead, *self.B.shape)

    def sparse_jacobians(self, x: Tensor, u: Tensor):
        """(pattern, f_x on it (..., nnz), f_u (..., n, m)) with the ``ColumnPattern`` of A's
        and the quadratic term's nonzeros (and the diagonal), shared by every x; None when the
        term has no sparse Jacobian (``QuadraticTerm.jacobian_entries``) or f_x is denser than
        ``SPARSE_JACOBIAN_MAX_DENSITY``.  O(nnz) per sample instead of O(n²)."""
        self._check_input(x, "x", self.state_dim)
        self._check_input(u, "u", self.control_dim)
        entries = self.G.jacobian_entries(x)
        if entries is None:
            return None
        rows, cols, vals = entries
        key = tuple((b.data_ptr(), b._version) for b in (self.A, *self.G.buffers()))
        cached = getattr(self, "_pattern_cache", None)
        if cached is None or cached[0] != key:
            mask = self.A != 0
            mask[rows, cols] = True
            n = self.state_dim
            dense = int(mask.sum()) > SPARSE_JACOBIAN_MAX_DENSITY * n * n
            pattern = None if dense else ColumnPattern(mask)
            cached = (key, pattern, None if pattern is None else
                      (pattern.gather(self.A), pattern.positions(rows, cols)))
            self._pattern_cache = cached
        pattern = cached[1]
        if pattern is None:
            return None
        base, where = cached[2]
        lead = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        fx = base.expand(*lead, -1).clone().index_add_(-1, where, vals.expand(*lead, -1))
        return pattern, fx, self.B.expand(*lead, *self.B.shape)

    def output(self, x: Tensor) -> Tensor:
        """y = C x (..., p) from x (..., n)."""
        self._check_input(x, "x", self.state_dim)
        return x @ self.C.mT

    def project(self, projection, *, biorth_tol: float | None = 1e-8) -> ReducedQuadraticSystem:
        """Petrov-Galerkin ROM: A_r = Wᵀ A V, G_r = Wᵀ G (V ⊗ V), B_r = Wᵀ B, C_r = C V.

        ``projection`` has ``V`` and ``W`` (n, r) (arrays or tensors).  Raises a ValueError if
        max |WᵀV - I| > biorth_tol (None skips the check).
        """
        V, W = (self._basis(getattr(projection, k, None), k) for k in ("V", "W"))
        if V.shape != W.shape:
            raise ValueError(
                f"V and W must have equal shapes, got {tuple(V.shape)} and {tuple(W.shape)}"
            )
        if biorth_tol is not None:
            eye = torch.eye(V.shape[1], dtype=V.dtype, device=V.device)
            err = float((W.mT @ V - eye).abs().max())
            if err > biorth_tol:
                raise ValueError(f"W^T V must be I, but max|W^T V - I| = {err:.3g} > {biorth_tol}")
        return ReducedQuadraticSystem(
            W.mT @ self.A @ V, self.G.project(V, W), W.mT @ self.B, self.C @ V, V, W,
            dtype=self.A.dtype, device=self.A.device,
        )

    def _basis(self, value, name: str) -> Tensor:
        if value is None:
            raise ValueError(f"projection must have attributes V and W (n, r); {name} is missing")
        return _matrix(value, name, (self.state_dim, None), self.A.dtype, self.A.device)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, output_dim={self.output_dim}"


class ReducedQuadraticSystem(QuadraticSystem):
    """A QuadraticSystem of order r obtained by projection, carrying ``V``, ``W`` (n, r)."""

    def __init__(self, A, G, B, C, V, W, *, dtype=torch.float64, device=None):
        super().__init__(A, G, B, C, dtype=dtype, device=device)
        r = self.state_dim
        self.register_buffer("V", _matrix(V, "V", (None, r), self.A.dtype, self.A.device))
        self.register_buffer("W", _matrix(W, "W", tuple(self.V.shape), self.A.dtype, self.A.device))

    def lift(self, x_r: Tensor) -> Tensor:
        """V x_r (..., n) from x_r (..., r)."""
        self._check_input(x_r, "x_r", self.state_dim)
        return x_r @ self.V.mT

    def restrict(self, x: Tensor) -> Tensor:
        """Wᵀ x (..., r) from a full state x (..., n), e.g. the ROM's initial state."""
        self._check_input(x, "x", self.V.shape[0])
        return x @ self.W
