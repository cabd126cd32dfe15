"""Sparse matrices as small torch Modules (their nonzeros as buffers), for operators that must
never be dense at large n: output matrices, mass-matrix state weights.

Shapes: S (p, n); x (..., n) -> S x (..., p).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
import torch
from torch import Tensor, nn

from torch_ilqr._internal.validation import to_numpy

# Step Jacobians with at most this fraction of nonzeros go to the compiled backward pass in
# CSC form (``lq.compiled.column_pattern``; models that know their pattern hand it over)
SPARSE_JACOBIAN_MAX_DENSITY = 0.25

# below this size a sparse weight's definiteness is checked by a dense eigendecomposition
DENSE_CHECK_MAX = 2000
# largest temporary of SparseMatrix.matvec, in entries (2**24 float64 = 128 MiB)
CHUNK_ENTRIES = 2**24


class SparseMatrix(nn.Module):
    """A (p, n) matrix from its nonzeros: ``rows``, ``cols`` (nnz,) long, ``values`` (nnz,)."""

    def __init__(self, rows: Tensor, cols: Tensor, values: Tensor, shape: tuple[int, int]):
        super().__init__()
        self.shape = (int(shape[0]), int(shape[1]))
        self.register_buffer("rows", rows.long())
        self.register_buffer("cols", cols.long())
        self.register_buffer("values", values)

    @classmethod
    def from_scipy(cls, S, *, dtype=torch.float64, device=None, name: str = "C") -> SparseMatrix:
        S = scipy.sparse.coo_matrix(S)
        if not np.isfinite(S.data).all():
            raise ValueError(f"{name} must have finite entries")
        return cls(*(torch.as_tensor(a, device=device) for a in (S.row, S.col)),
                   torch.as_tensor(S.data, dtype=dtype, device=device), S.shape)

    def matvec(self, x: Tensor) -> Tensor:
        """S x (..., p) from x (..., n).  The leading dims are processed in chunks so that the
        temporaries stay below CHUNK_ENTRIES entries (a trajectory of n = 10⁶ states is never
        copied nnz/n times at once).  On the CPU, without autograd, by SciPy's CSR product
        (~3x faster than the index_select/index_add_ path at n = 10⁵, 501 states)."""
        lead, n = x.shape[:-1], x.shape[-1]
        flat = x.reshape(-1, n)
        out = x.new_zeros(flat.shape[0], self.shape[0])
        fast = x.device.type == "cpu" and self.values.device.type == "cpu" and not (
            torch.is_grad_enabled() and (x.requires_grad or self.values.requires_grad))
        # SciPy: 8 states at a time (S @ rows.T), the fastest block at n = 10⁵ (cache-sized
        # transposes)
        step = 8 if fast else max(1, CHUNK_ENTRIES // max(self.values.numel(), 1))
        for lo in range(0, flat.shape[0], step):
            rows = flat[lo:lo + step]
            if fast:
                out[lo:lo + step] = torch.from_numpy(
                    np.asarray(self._csr() @ rows.detach().numpy().T).T)
                continue
            prod = self.values * rows.index_select(-1, self.cols)
            out[lo:lo + step].index_add_(-1, self.rows, prod)
        return out.reshape(*lead, self.shape[0])

    def _csr(self) -> scipy.sparse.csr_matrix:
        """S as SciPy CSR, rebuilt when a buffer changes."""
        key = tuple((t.data_ptr(), t._version) for t in (self.rows, self.cols, self.values))
        cached = getattr(self, "_csr_cache", None)
        if cached is None or cached[0] != key:
            cached = (key, self.to_scipy())
            self._csr_cache = cached
        return cached[1]

    def dense(self) -> Tensor:
        out = self.values.new_zeros(self.shape)
        return out.index_put_((self.rows, self.cols), self.values, accumulate=True)

    def to_scipy(self) -> scipy.sparse.csr_matrix:
        return scipy.sparse.csr_matrix(
            (to_numpy(self.values), (to_numpy(self.rows), to_numpy(self.cols))), self.shape)

    def extra_repr(self) -> str:
        return f"shape={self.shape}, nnz={self.values.numel()}"


def is_sparse(M) -> bool:
    return isinstance(M, SparseMatrix)


def to_dense(M) -> Tensor:
    """A dense tensor of M (a SparseMatrix or a tensor, returned as is)."""
    return M.dense() if isinstance(M, SparseMatrix) else M


def apply_rows(M, X: Tensor) -> Tensor:
    """X Mᵀ over the last dim: (..., n) -> (..., p) for M (p, n) dense or sparse."""
    return M.matvec(X) if isinstance(M, SparseMatrix) else X @ M.mT


def sparse_weight(S, name: str, *, dtype=torch.float64, device=None,
                  rtol: float = 1e-10) -> SparseMatrix:
    """A symmetric positive semidefinite scipy.sparse (n, n) weight as a SparseMatrix.

    Symmetry to ``rtol`` relative to max |S|; semidefiniteness from Gershgorin (a nonnegative,
    weakly diagonally dominant S), else the smallest eigenvalue (dense below DENSE_CHECK_MAX
    states, Lanczos above) must be >= -rtol · max |eigenvalue|.
    """
    S = scipy.sparse.csr_matrix(S, dtype=np.float64)
    n = S.shape[0]
    if S.shape != (n, n):
        raise ValueError(f"{name} must be a square sparse matrix, got shape {S.shape}")
    if not np.isfinite(S.data).all():
        raise ValueError(f"{name} must have finite entries")
    scale = max(float(abs(S).max()) if S.nnz else 0.0, 1e-300)
    asym = float(abs(S - S.T).max()) if S.nnz else 0.0
    if asym > rtol * scale:
        raise ValueError(f"{name} must be symmetric, but max|{name} - {name}^T| = {asym:.3g}")
    diag = S.diagonal()
    off = np.asarray(abs(S).sum(axis=1)).ravel() - np.abs(diag)
    if not (diag >= 0).all() or not (diag - off >= -rtol * scale).all():
        if n <= DENSE_CHECK_MAX:
            eig = np.linalg.eigvalsh(S.toarray())
            lo, top = eig[0], np.abs(eig).max()
        else:
            lo = scipy.sparse.linalg.eigsh(S, k=1, which="SA", tol=1e-8)[0][0]
            top = scipy.sparse.linalg.eigsh(S, k=1, which="LM", tol=1e-8)[0][0]
        if lo < -rtol * abs(top):
            raise ValueError(f"{name} must be symmetric positive semidefinite, but its smallest "
                             f"eigenvalue is {lo:.3g}")
    return SparseMatrix.from_scipy(S, dtype=dtype, device=device, name=name)


class ColumnPattern:
    """The nonzero positions of (n, n) matrices in CSC order, the diagonal always included:
    ``ptr`` (n+1,) column pointers, ``rows`` and ``cols`` (nnz,), ``diagonal`` (n,) the
    positions of the entries (i, i).  Values on the pattern are (..., nnz) tensors."""

    def __init__(self, mask: Tensor):
        n = mask.shape[-1]
        if mask.shape != (n, n):
            raise ValueError(f"mask must be a square (n, n) matrix, got {tuple(mask.shape)}")
        eye = torch.eye(n, dtype=torch.bool, device=mask.device)
        self.n = n
        self.cols, self.rows = (mask.bool() | eye).mT.nonzero().unbind(-1)  # column-major
        self.ptr = torch.zeros(n + 1, dtype=torch.long, device=mask.device)
        self.ptr[1:] = torch.bincount(self.cols, minlength=n).cumsum(0)
        self.diagonal = self.positions(eye.nonzero()[:, 0], eye.nonzero()[:, 1])

    @property
    def nnz(self) -> int:
        return int(self.rows.numel())

    def positions(self, rows: Tensor, cols: Tensor) -> Tensor:
        """The positions (k,) of entries (rows[k], cols[k]), all in the pattern."""
        keys = self.cols * self.n + self.rows  # increasing in CSC order
        where = torch.searchsorted(keys, cols * self.n + rows)
        if not bool((keys[where.clamp(max=keys.numel() - 1)] == cols * self.n + rows).all()):
            raise ValueError("entries outside the sparsity pattern")
        return where

    def gather(self, M: Tensor) -> Tensor:
        """M's values on the pattern, (..., nnz) from M (..., n, n)."""
        return M.flatten(-2).index_select(-1, self.rows * self.n + self.cols)

    def dense(self, values: Tensor) -> Tensor:
        """(..., n, n) from values (..., nnz)."""
        n = self.n
        out = values.new_zeros(*values.shape[:-1], n * n)
        return out.index_copy_(-1, self.rows * n + self.cols, values).unflatten(-1, (n, n))
