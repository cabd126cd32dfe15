"""General sparse quadratic descriptor models, E xdot = A x + H (x ⊗ x) + B u, y = C x.

Any sparsity pattern of E, A (a user's own finite-element or finite-difference model): every
per-step operation costs O(nnz), and no n x n dense or n²-sized object is formed (dense
Jacobians only on request, at small n).  Shapes: n state, m control, p output, r reduced
order; x (..., n), u (..., m).  Kronecker convention of the thesis: (x ⊗ x)[j n + k] = x_j x_k,
so H is (n, n²) and H (x ⊗ x)_i = Σ_jk H[i, j n + k] x_j x_k.

``DescriptorModel`` is the interface that the descriptor models share (the cyclic 1-D
``DescriptorQuadraticSystem`` and ``SparseQuadraticSystem``): ``rhs``, ``apply_mass_inverse``,
``forward`` = E⁻¹ rhs, ``output``, the hooks ``DiscretizedSystem`` steps backward Euler with
(``descriptor_form``, ``backward_euler_newton``, ``backward_euler_linearization``) and the
sparse exports ``balance`` reads (``E``, ``A_sparse``, ``F``, ``C_matrix``).

The quadratic term is held twice, both O(nnz(H)): as a ``SparseQuadraticTerm`` (torch, for
``rhs``, exports and autograd) and as a ``KroneckerPattern`` (SciPy CSR, for the Newton
iteration and the projection).  Sparse solves use SciPy's SuperLU on the CPU in float64.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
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
from torch_ilqr.systems.base import DescriptorModel
from torch_ilqr.systems.quadratic import QuadraticTerm, ReducedQuadraticSystem, SparseQuadraticTerm

# dense Jacobians (``jacobians``, ``backward_euler_linearization(...).dense()``) up to this n
DENSE_JACOBIAN_MAX = 4096
# largest temporary of the chunked projection of H, in entries (2**22 float64 = 32 MiB)
PROJECTION_CHUNK_ENTRIES = 2**22


def as_scipy_sparse(value, name: str, shape: tuple | None = None) -> scipy.sparse.csr_matrix:
    """``value`` (scipy.sparse, torch sparse COO/CSR, or dense array/tensor) as float64 CSR,
    checked for ``shape`` (None entries: any size) and finite entries."""
    if isinstance(value, Tensor) and value.layout == torch.sparse_coo:
        t = value.detach().coalesce().cpu()
        if t.ndim != 2:
            raise ValueError(f"{name} must be a 2-D matrix, got shape {tuple(t.shape)}")
        rows, cols = t.indices().numpy()
        S = scipy.sparse.csr_matrix((t.values().double().numpy(), (rows, cols)), t.shape)
    elif isinstance(value, Tensor) and value.layout == torch.sparse_csr:
        t = value.detach().cpu()
        S = scipy.sparse.csr_matrix((t.values().double().numpy(), t.col_indices().numpy(),
                                     t.crow_indices().numpy()), t.shape)
    elif scipy.sparse.issparse(value):
        S = scipy.sparse.csr_matrix(value, dtype=np.float64)
    else:
        dense = to_numpy(as_tensor(value, name, dtype=torch.float64))
        if dense.ndim != 2:
            raise ValueError(f"{name} must be a 2-D matrix, got shape {dense.shape}")
        S = scipy.sparse.csr_matrix(dense)
    if shape is not None and (len(S.shape) != 2 or any(
            e is not None and e != s for e, s in zip(shape, S.shape, strict=True))):
        shown = tuple("*" if e is None else e for e in shape)
        raise ValueError(f"{name} must have shape {shown}, got {S.shape}")
    if not np.isfinite(S.data).all():
        bad = int((~np.isfinite(S.data)).sum())
        raise ValueError(f"{name} must be finite, but {bad} of its stored entries are inf/nan")
    S.sum_duplicates()
    return S


def quadratic_entries(H, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The nonzeros (i, j, k, v) of H (n, n²) (scipy/torch sparse, dense, or a
    ``QuadraticTerm``), so that H (x ⊗ x)_i = Σ v x_j x_k."""
    if isinstance(H, SparseQuadraticTerm):
        if H.state_dim != n:
            raise ValueError(f"H must act on {n} states, got a term with state_dim={H.state_dim}")
        i, j, k = (a.numpy() for a in H.indices.cpu())
        return i, j, k, H.values.detach().double().cpu().numpy()
    if isinstance(H, QuadraticTerm):
        if H.state_dim != n:
            raise ValueError(f"H must act on {n} states, got a term with state_dim={H.state_dim}")
        return quadratic_entries(SparseQuadraticTerm.from_dense(H.dense().detach()), n)
    S = as_scipy_sparse(H, "H", (n, n * n)).tocoo()
    cols = S.col.astype(np.int64)
    return S.row.astype(np.int64), cols // n, cols % n, S.data


class KroneckerPattern:
    """q(x) = H (x ⊗ x) in CSR form: with Hs the part of H symmetric in (j, k),
    K(x)[i, j] = Σ_k Hs[i, j, k] x_k is sparse on the pattern P = {(i, j)}, and
    q(x) = K(x) x, ∂q/∂x = 2 K(x).  ``coef`` (|P|, n) CSR maps x to K(x)'s values on P;
    ``indptr``, ``indices`` give P as an (n, n) CSR structure.  O(nnz(H)) memory and work.
    """

    def __init__(self, i, j, k, v, n: int):
        self.n = n
        rows = np.concatenate([i, i])
        first, second = np.concatenate([j, k]), np.concatenate([k, j])
        pattern = scipy.sparse.csr_matrix(
            (np.ones(rows.size), (rows, first)), shape=(n, n))  # sums duplicates, sorted
        pattern.sort_indices()
        self.indptr, self.indices = pattern.indptr, pattern.indices
        self.size = int(self.indices.size)
        self.rows = np.repeat(np.arange(n), np.diff(self.indptr))  # i of each position
        position = self._positions(rows, first)
        self.coef = scipy.sparse.csr_matrix(
            (0.5 * np.concatenate([v, v]), (position, second)), shape=(self.size, n))
        # |H| row sums, for rounding bounds: Σ_jk |H[i, j, k]|
        self.abs_row_sum = np.bincount(i, weights=np.abs(v), minlength=n)

    def _positions(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Positions in P of the entries (rows, cols), all in P (P's keys i n + j ascend)."""
        pattern_keys = self.rows.astype(np.int64) * self.n + self.indices
        return np.searchsorted(pattern_keys, rows.astype(np.int64) * self.n + cols)

    def values(self, X: np.ndarray) -> np.ndarray:
        """K(x)'s values on P for the columns x of X (n, b): (|P|, b)."""
        return np.asarray(self.coef @ X)

    def matrix(self, values: np.ndarray) -> scipy.sparse.csr_matrix:
        """K as CSR (n, n) from its values (|P|,) on P."""
        return scipy.sparse.csr_matrix((values, self.indices, self.indptr), (self.n, self.n))

    def apply(self, X: np.ndarray) -> np.ndarray:
        """q(x) (n, b) for the columns of X (n, b): row sums of K ⊙ x_j."""
        prod = self.values(X) * X[self.indices]
        out = np.zeros((self.n, X.shape[1]))
        _row_sums(prod, self.indptr, out)
        return out

    def project(self, V: np.ndarray, W: np.ndarray) -> np.ndarray:
        """G_r[a, b, c] = Σ_i W[i, a] (H (V_b ⊗ V_c))_i (r, r, r), with G_r symmetric in (b, c).

        T = coef V (|P|, r) holds K(V_c) on P; G_r = Σ_p W[i_p] ⊗ V[j_p] ⊗ T[p] summed row
        block by row block: O(nnz(H) r + |P| r² + n r³) work, O(chunk r²) memory, never V ⊗ V.
        """
        r = V.shape[1]
        T = np.asarray(self.coef @ V)
        out = np.zeros((r, r * r))
        step = max(1, PROJECTION_CHUNK_ENTRIES // max(r * r, 1))
        lo = 0
        while lo < self.n:
            hi = int(np.searchsorted(self.indptr, self.indptr[lo] + step, side="right")) - 1
            hi = min(max(hi, lo + 1), self.n)
            a, b = self.indptr[lo], self.indptr[hi]
            outer = (V[self.indices[a:b], :, None] * T[a:b, None, :]).reshape(b - a, r * r)
            block = np.zeros((hi - lo, r * r))
            _row_sums(outer, self.indptr[lo:hi + 1] - a, block)
            out += W[lo:hi].T @ block
            lo = hi
        return out.reshape(r, r, r)


def _row_sums(values: np.ndarray, indptr: np.ndarray, out: np.ndarray) -> None:
    """out[i] = Σ_{p in [indptr[i], indptr[i+1])} values[p] (values (P, b), out (rows, b))."""
    nonempty = np.flatnonzero(np.diff(indptr))
    if nonempty.size:
        out[nonempty] = np.add.reduceat(values, indptr[nonempty], axis=0)


class SparseQuadraticSystem(DescriptorModel):
    """E xdot = A x + H (x ⊗ x) + B u,  y = C x, for any sparsity pattern.

    Args:
        A: (n, n) scipy.sparse, torch sparse COO/CSR or dense.
        H: (n, n²) scipy.sparse / torch sparse / dense matrix, or a ``QuadraticTerm`` (a
            ``SparseQuadraticTerm`` is used as is).
        B: (n, m) dense or sparse (stored dense: O(n m)).
        C: None (the identity, implicit), or (p, n) dense or sparse (a ``SparseMatrix``).
        E: None (the identity) or an invertible (n, n) sparse/dense mass matrix, factored once
            by SuperLU.

    Attributes: ``A_matrix``, ``E_matrix`` (``SparseMatrix``; E None for the identity),
    ``quadratic`` (a ``SparseQuadraticTerm``, stored with j <= k), buffer ``B`` (n, m),
    ``C_matrix``; properties ``E``, ``A_sparse`` (scipy CSR) and ``F`` (= B).  The matrices
    are copied at construction: build a new system to change them.  ``forward`` = E⁻¹ rhs costs
    O(nnz) per sample; ``jacobians`` is dense and refused above DENSE_JACOBIAN_MAX states.
    """

    def __init__(self, A, H, B, C=None, *, E=None, dtype=torch.float64, device=None):
        A_csr = as_scipy_sparse(A, "A")
        n = A_csr.shape[0]
        if A_csr.shape != (n, n) or n < 1:
            raise ValueError(f"A must be a square (n, n) matrix, got shape {A_csr.shape}")
        E_csr = None if E is None else as_scipy_sparse(E, "E", (n, n))
        if scipy.sparse.issparse(B) or (isinstance(B, Tensor) and B.layout != torch.strided):
            B = as_scipy_sparse(B, "B", (n, None)).toarray()
        B = as_tensor(B, "B", dtype=dtype, device=device)
        check_shape(B, "B", (n, None))
        check_finite(B, "B")
        super().__init__(n, B.shape[1])
        self.register_buffer("B", B)
        self._A, self._E = A_csr, E_csr
        self.A_matrix = SparseMatrix.from_scipy(A_csr, dtype=dtype, device=device, name="A")
        self.E_matrix = None if E_csr is None else SparseMatrix.from_scipy(
            E_csr, dtype=dtype, device=device, name="E")
        i, j, k, v = quadratic_entries(H, n)
        if not np.isfinite(v).all():
            raise ValueError("H must be finite, but it has inf/nan entries")
        self.kron = KroneckerPattern(i, j, k, v, n)
        self.quadratic = _upper_term(i, j, k, v, n, dtype, device)
        self._set_output(C)
        self._mass_lu = None
        self._newton = None

    def _set_output(self, C) -> None:
        n, like = self.state_dim, self.B
        self.output_dim = n
        if C is None:
            self.C_matrix = None
            return
        if scipy.sparse.issparse(C) or (isinstance(C, Tensor) and C.layout != torch.strided):
            C = as_scipy_sparse(C, "C", (None, n))
            self.C_matrix = SparseMatrix.from_scipy(C, dtype=like.dtype, device=like.device)
        else:
            C = as_tensor(C, "C", dtype=like.dtype, device=like.device)
            check_shape(C, "C", (None, n))
            check_finite(C, "C")
            self.register_buffer("C_matrix", C)
        self.output_dim = C.shape[0]

    # -- sparse exports ------------------------------------------------------------------
    @property
    def E(self) -> scipy.sparse.csr_matrix:
        """E as scipy CSR (n, n) (the identity when built with E=None)."""
        return scipy.sparse.identity(self.state_dim, format="csr") if self._E is None else self._E

    @property
    def A_sparse(self) -> scipy.sparse.csr_matrix:
        return self._A

    @property
    def F(self) -> Tensor:
        """The input matrix B (n, m), under the descriptor models' common name."""
        return self.B

    @property
    def has_mass(self) -> bool:
        return self._E is not None

    # -- evaluation ----------------------------------------------------------------------
    def check_input(self, t: Tensor, name: str, dim: int) -> None:
        check_input(t, name, dim, self.B)

    def rhs(self, x: Tensor, u: Tensor) -> Tensor:
        """A x + H (x ⊗ x) + B u (..., n); leading dims broadcast."""
        self.check_input(x, "x", self.state_dim)
        self.check_input(u, "u", self.control_dim)
        return self.A_matrix.matvec(x) + self.quadratic(x) + u @ self.B.mT

    def mass_lu(self):
        """SuperLU of E (cached); ValueError when E is singular."""
        if self._mass_lu is None:
            self._mass_lu = factor(self._E, "E")
        return self._mass_lu

    def apply_mass_inverse(self, v: Tensor) -> Tensor:
        """E⁻¹ v (..., n): one sparse LU solve with every sample as a right-hand side."""
        if self._E is None:
            return v
        flat = to_numpy(v.detach().reshape(-1, self.state_dim)).astype(np.float64).T
        out = self.mass_lu().solve(np.ascontiguousarray(flat))
        return torch.from_numpy(np.ascontiguousarray(out.T)).to(v).reshape(v.shape)

    def rhs_jacobian(self, x: Tensor) -> scipy.sparse.csr_matrix:
        """∂rhs/∂x = A + 2 K(x) as scipy CSR (n, n) at one state x (n,)."""
        self.check_input(x, "x", self.state_dim)
        X = to_numpy(x.detach().reshape(-1, 1)).astype(np.float64)
        return self._A + 2.0 * self.kron.matrix(self.kron.values(X)[:, 0])

    def jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """f_x = E⁻¹ (A + J_H(x)) (..., n, n) and f_u = E⁻¹ B (..., n, m), dense: only up to
        DENSE_JACOBIAN_MAX states (the ROM is where dense Jacobians belong at large n)."""
        self.check_input(x, "x", self.state_dim)
        self.check_input(u, "u", self.control_dim)
        n, m = self.state_dim, self.control_dim
        _check_dense_size(n, "jacobians")
        lead = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        J = self.A_matrix.dense() + self.quadratic.jacobian(x)
        fx = self.apply_mass_inverse(J.mT.contiguous()).mT
        fu = self.apply_mass_inverse(self.B.mT.contiguous()).mT
        return fx.expand(*lead, n, n), fu.expand(*lead, n, m)

    def output(self, x: Tensor) -> Tensor:
        """y = C x (..., p)."""
        self.check_input(x, "x", self.state_dim)
        if self.C_matrix is None:
            return x
        if isinstance(self.C_matrix, SparseMatrix):
            return self.C_matrix.matvec(x)
        return x @ self.C_matrix.mT

    # -- backward Euler hooks --------------------------------------------------------------
    def backward_euler_newton(self, dt: float, batch: int, mode: str = "auto"):
        """The Newton solver of backward-Euler steps (``SparseBackwardEulerNewton``), cached
        per (dt, mode); ``batch`` is accepted for the descriptor interface (any batch works)."""
        from torch_ilqr.systems.sparse_backward_euler import SparseBackwardEulerNewton

        key = (float(dt), mode)
        if self._newton is None or self._newton[0] != key:
            self._newton = (key, SparseBackwardEulerNewton(self, dt, mode=mode))
        return self._newton[1]

    def backward_euler_linearization(self, x_next: Tensor, dt: float):
        """The Jacobians of the backward-Euler steps ending at x_next (..., n), matrix-free:
        A_k = M_k⁻¹ E, B_k = M_k⁻¹ dt B with M_k = E − dt (A + J_H(x_next))."""
        from torch_ilqr.systems.sparse_backward_euler import SparseBackwardEulerLinearization

        return SparseBackwardEulerLinearization(self, x_next, dt)

    # -- reduction -----------------------------------------------------------------------
    def project(self, projection, *, biorth_tol: float | None = 1e-8) -> ReducedQuadraticSystem:
        """Petrov–Galerkin ROM of order r: A_r = W_dᵀ A V, G_r = W_dᵀ H (V ⊗ V), B_r = W_dᵀ B,
        C_r = C V, in O(nnz r + nnz(H) r + |P| r² + n r³) (``KroneckerPattern.project``).

        ``projection`` has V, W (n, r); with an attribute ``E`` (not None) it is in descriptor
        form, W_d = W and W_dᵀ E V = I (as low-rank balancing returns it); without, W is the
        test basis of the explicit model E⁻¹(...) (Wᵀ V = I) and W_d = E⁻ᵀ W.  The ROM carries
        W_e = Eᵀ W_d, so ``restrict(x) = W_eᵀ x``.  ValueError if max|W_eᵀ V − I| > biorth_tol.
        """
        V, W = (self._basis(getattr(projection, k, None), k) for k in ("V", "W"))
        if V.shape != W.shape:
            raise ValueError(f"V and W must have equal shapes, got {V.shape} and {W.shape}")
        descriptor_form = getattr(projection, "E", None) is not None
        if self._E is None:
            W_d = W
        elif descriptor_form:
            W_d = W
        else:
            W_d = self.mass_lu().solve(np.ascontiguousarray(W), trans="T")
        W_e = W_d if self._E is None else np.asarray(self._E.T @ W_d)
        if biorth_tol is not None:
            err = float(np.abs(W_e.T @ V - np.eye(V.shape[1])).max())
            if err > biorth_tol:
                raise ValueError(f"W^T E V must be I, but max|W^T E V - I| = {err:.3g} > "
                                 f"{biorth_tol}")
        like = self.B
        A_r = W_d.T @ np.asarray(self._A @ V)
        G_r = self.kron.project(V, W_d)
        B_r = W_d.T @ to_numpy(self.B.detach().double())
        Vt = torch.as_tensor(V, dtype=like.dtype, device=like.device)
        C_r = self.output(Vt.mT.contiguous()).mT
        return ReducedQuadraticSystem(A_r, G_r, B_r, C_r, Vt, W_e, dtype=like.dtype,
                                      device=like.device)

    def _basis(self, value, name: str) -> np.ndarray:
        if value is None:
            raise ValueError(f"projection must have attributes V and W (n, r); {name} is missing")
        t = as_tensor(value, name, dtype=torch.float64)
        check_shape(t, name, (self.state_dim, None))
        check_finite(t, name)
        return to_numpy(t.detach().cpu())

    def extra_repr(self) -> str:
        return (f"{super().extra_repr()}, output_dim={self.output_dim}, nnz(A)={self._A.nnz}, "
                f"nnz(H)={self.quadratic.values.numel()}, mass={'E' if self.has_mass else 'I'}")


def _upper_term(i, j, k, v, n: int, dtype, device) -> SparseQuadraticTerm:
    """The SparseQuadraticTerm of H with each pair stored once, j <= k (the same q(x))."""
    lo, hi = np.minimum(j, k), np.maximum(j, k)
    S = scipy.sparse.coo_matrix((v, (i, lo * n + hi)), shape=(n, n * n)).tocsr()
    S.sum_duplicates()
    S.eliminate_zeros()
    S = S.tocoo()
    cols = S.col.astype(np.int64)
    idx = torch.as_tensor(np.stack([S.row.astype(np.int64), cols // n, cols % n]), device=device)
    return SparseQuadraticTerm(idx, torch.as_tensor(S.data, dtype=dtype, device=device), n)


def factor(M, name: str):
    """SuperLU of a sparse (n, n) M (COLAMD ordering); ValueError naming M when singular."""
    try:
        return scipy.sparse.linalg.splu(scipy.sparse.csc_matrix(M), permc_spec="COLAMD")
    except RuntimeError as exc:
        raise ValueError(f"{name} is singular (SuperLU: {exc})") from exc


def _check_dense_size(n: int, what: str) -> None:
    if n > DENSE_JACOBIAN_MAX:
        raise ValueError(
            f"{what} forms dense (n, n) Jacobians, refused for n = {n} > DENSE_JACOBIAN_MAX = "
            f"{DENSE_JACOBIAN_MAX}; reduce the model (problems.balance/reduce) and run iLQR on "
            "the ROM, or use the matrix-free apply_A/apply_B")
