"""Low-rank factors: the factor type, argument handling, orthonormal bases and column
compression, shared by LR-ADI, RADI and low-rank balancing.  Shapes: n state, k columns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from torch_ilqr.reduction._checks import as_matrix

_EPS = np.finfo(np.float64).eps


@dataclass(frozen=True, eq=False)
class LowRankFactor:
    """``X ~ Z Z^T`` from an iterative low-rank solver.

    Attributes
    ----------
    Z : (n, k) real factor.
    residual_norms : (iterations,) relative residual 2-norm after each step (the stopping test).
    iterations : int, solves (a complex pair counts twice for RADI, once for LR-ADI).
    shifts : (iterations,) complex, the shifts used.
    converged : bool, whether the last residual norm is <= tol.
    feedback : (n, q) or None, RADI only: ``K = G X Q``, e.g. ``E^T X B`` for the control form.
    """

    Z: np.ndarray
    residual_norms: np.ndarray
    iterations: int
    shifts: np.ndarray
    converged: bool
    feedback: np.ndarray | None = field(default=None, repr=False)

    @property
    def rank(self) -> int:
        """k, the number of columns of Z."""
        return self.Z.shape[1]


# --- argument handling ----------------------------------------------------------------------


def as_sparse_square(value, name: str, n: int | None = None) -> scipy.sparse.csc_array:
    """``value`` (scipy.sparse or array-like) as a finite real csc array (n, n)."""
    if scipy.sparse.issparse(value):
        M = scipy.sparse.csc_array(value, dtype=None)
        if np.iscomplexobj(M.data):
            raise ValueError(f"{name} must be real, got dtype {M.dtype}")
        M = M.astype(np.float64)
        if not np.isfinite(M.data).all():
            raise ValueError(f"{name} must be finite, but some of its stored entries are inf/nan")
    else:
        M = scipy.sparse.csc_array(as_matrix(value, name))
    size = M.shape[0] if n is None else n
    if M.shape != (size, size) or size == 0:
        want = "a non-empty square matrix (n, n)" if n is None else f"shape ({n}, {n})"
        raise ValueError(f"{name} must be {want}, got shape {M.shape}")
    return M


def pencil(A, E, transpose: bool) -> tuple[scipy.sparse.csc_array, scipy.sparse.csc_array]:
    """(F, G) = (A, E) or (A^T, E^T) as csc arrays; E None gives the identity."""
    F = as_sparse_square(A, "A")
    n = F.shape[0]
    G = scipy.sparse.identity(n, format="csc") if E is None else as_sparse_square(E, "E", n)
    if transpose:
        F, G = F.T.tocsc(), G.T.tocsc()
    return F, G


def _columns(value, name: str, n: int) -> np.ndarray:
    M = as_matrix(value, name)
    if M.shape[0] != n or M.shape[1] == 0:
        raise ValueError(f"{name} must have shape ({n}, k) with k >= 1, got {M.shape}")
    return M


def _rows(value, name: str, n: int) -> np.ndarray:
    M = as_matrix(value, name)
    if M.shape[1] != n or M.shape[0] == 0:
        raise ValueError(f"{name} must have shape (k, {n}) with k >= 1, got {M.shape}")
    return M


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def _gram_norm(H: np.ndarray) -> float:
    """||H^T H||_2 = ||H||_2^2, from the small Gram matrix."""
    if H.shape[1] == 0:
        return 0.0
    return float(np.linalg.eigvalsh(H.T @ H)[-1]) if H.shape[1] > 1 else float(H[:, 0] @ H[:, 0])


# --- building blocks ------------------------------------------------------------------------


def _gram_eigh(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (descending, clipped at 0) and eigenvectors of ``X^H X`` (k, k)."""
    w, U = np.linalg.eigh(X.conj().T @ X)
    return np.maximum(w[::-1], 0.0), U[:, ::-1]


def orthonormal_basis(X: np.ndarray, rtol: float = 1e-7) -> np.ndarray:
    """Q (n, j) with orthonormal columns spanning the directions of X (n, k) whose singular
    values exceed ``rtol * s_max`` (by the Gram matrix, twice for orthogonality to rounding)."""
    Q = X
    for _ in range(2):
        if Q.shape[1] == 0:
            return Q
        w, U = _gram_eigh(Q)
        keep = w > rtol**2 * w[0] if w[0] > 0 else np.zeros(w.shape, bool)
        Q = (Q @ U[:, keep]) / np.sqrt(w[keep])
        rtol = 1e-7  # the second pass only re-orthogonalizes
    return Q


def compress_columns(Z: np.ndarray, rtol: float = 1e-8) -> np.ndarray:
    """Z' (n, j), j <= k, with ``Z' Z'^T ~ Z Z^T``, columns by decreasing norm.

    ``Y = Z U`` with U the eigenvectors of ``Z^T Z`` (k, k), so ``Y Y^T = Z Z^T`` exactly; Y's
    columns are orthogonal and those with norm <= ``rtol * max norm`` are dropped, whence
    ``||Z Z^T - Z' Z'^T||_2 <= sum of the dropped squared norms <= k rtol^2 ||Z||_2^2``. The
    norms are measured on the columns of Y (accurate to ~eps ||Z||), not taken from the Gram
    eigenvalues (accurate only to ~sqrt(eps) ||Z||). O(n k^2) in level-3 products; a QR-based
    compression was ~10x slower at n = 10^5.
    """
    return _compress_blocks([Z], rtol)


_CHUNK_ROWS = 8192


def _row_products(blocks: list, U: np.ndarray):
    """(rows, [block_1 ... block_b][rows] @ U) over row chunks: Z U without forming Z."""
    n, k = blocks[0].shape[0], sum(b.shape[1] for b in blocks)
    # gathered into one column-major buffer: ~7x faster than np.hstack of many narrow blocks
    buffer = np.empty((min(_CHUNK_ROWS, n), k), order="F")
    for start in range(0, n, _CHUNK_ROWS):
        rows = slice(start, min(start + _CHUNK_ROWS, n))
        Zr, col = buffer[:rows.stop - start], 0
        for b in blocks:
            Zr[:, col:col + b.shape[1]] = b[rows]
            col += b.shape[1]
        yield rows, (Zr if U is None else Zr @ U)


def _compress_blocks(blocks: list, rtol: float) -> np.ndarray:
    """``compress_columns(hstack(blocks))`` by row chunks: memory for the result only."""
    n, k = blocks[0].shape[0], sum(b.shape[1] for b in blocks)
    if k == 0:
        return np.zeros((n, 0))
    gram = np.zeros((k, k))
    for _, Zr in _row_products(blocks, None):
        gram += Zr.T @ Zr
    U = np.linalg.eigh(gram)[1]
    squares = np.zeros(k)
    for _, Yr in _row_products(blocks, U):
        squares += np.einsum("ij,ij->j", Yr, Yr)
    norms = np.sqrt(squares)
    order = np.argsort(norms)[::-1]
    keep = order[norms[order] > rtol * norms[order[0]]] if norms[order[0]] > 0 else order[:0]
    out = np.empty((n, keep.size))
    for rows, Yr in _row_products(blocks, U[:, keep]):
        out[rows] = Yr
    return out
