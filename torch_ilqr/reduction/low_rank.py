"""Low-rank Lyapunov (LR-ADI) and Riccati (RADI) solvers for large sparse descriptor systems.

Shapes: n state, m input, p output, k factor columns; float64 throughout. A, E are scipy.sparse
matrices or dense arrays (n, n); E None is the identity. Each solver returns a real factor Z
(n, k) with ``X ~ Z Z^T``; no n x n matrix is ever formed.

Both solvers work on one "F-form" with F = A, G = E (or F = A^T, G = E^T for the transposed
equations)::

    Lyapunov:  F X G^T + G X F^T + H H^T = 0
    Riccati:   F X G^T + G X F^T - G X Q Q^T X G^T + H H^T = 0

* LR-ADI in the residual-factor form of Benner, Kuerschner & Saak (2013): ``W_0 = H``,
  ``V = (F + p G)^-1 W``, ``W <- W - 2 Re(p) G V'``; the residual is ``W W^T``, so the stopping
  test ``||W^T W||_2 / ||H^T H||_2 <= tol`` costs O(n k). A complex conjugate pair ``p, conj p``
  takes one complex solve and produces two real blocks (their "double step").
* RADI (Benner, Bujanovic, Kuerschner & Saak 2018): ``V = sqrt(-2 Re s) (F - K Q^T + s G)^-1 R``,
  ``Y = I - (V^H Q)(V^H Q)^H / (2 Re s)``, ``X += V Y^-1 V^H``, ``R += sqrt(-2 Re s) G V Y^-1``,
  ``K += G V Y^-1 (V^H Q)``; the Riccati residual is ``R R^T``. The solve with the low-rank
  update ``- K Q^T`` goes through Sherman-Morrison-Woodbury on one factorization of ``F + s G``.
  A complex shift is followed by its conjugate (two complex solves); afterwards R, K and the
  increment of X are real, and ``[Re Zc, Im Zc]`` is a real factor of it.

Shifted solves (``_ShiftedSolver``): one sparse LU (``splu``) per shift, or, for a cyclic
tridiagonal pencil (the periodic 1-D FE models), LAPACK's tridiagonal ``gttrf``/``gttrs`` with a
Sherman-Morrison-Woodbury correction for the two corners: O(n k) per shift.

Shifts. LR-ADI: "projection" shifts (default; as in M-M.E.S.S. and pyMOR): the stable Ritz values
of the pencil projected onto the span of the latest factor block, recomputed whenever the last
batch is used up; the first batch comes from the span of H. They adapt to the part of the
spectrum the residual still lives on and need no Arnoldi runs with E^-1 A and its inverse, which
for a singular A (the Burgers mean mode) would not even exist; so Penzl's heuristic is not
implemented. Explicit shifts (an array, cycled) can be passed instead. RADI: "residual
Hamiltonian" shifts (the RADI paper, Sec. 4.4): the Hamiltonian of the residual equation,
projected onto the latest blocks, and its stable eigenvalue whose eigenvector has the largest
X-part, one per step. They are closed-loop eigenvalue estimates, hence stable also for a
marginal or unstable A.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from torch_ilqr._validation import check_positive, warn_at_caller
from torch_ilqr.reduction._checks import as_matrix, check_spd
from torch_ilqr.reduction.projection import ReductionWarning
from torch_ilqr.systems import compiled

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


def _cyclic_diagonals(M, n: int):
    """(sub, main, super, corner (0, n-1), corner (n-1, 0)) of M (n, n) when all its nonzeros
    lie on the three cyclic diagonals (offset 0, +1, -1 mod n), else None."""
    coo = scipy.sparse.coo_array(M)
    nonzero = coo.data != 0
    offset = (coo.col[nonzero].astype(np.int64) - coo.row[nonzero]) % n
    if not np.isin(offset, (0, 1, n - 1)).all():
        return None
    csr = scipy.sparse.csr_array(M)
    return (np.asarray(csr.diagonal(-1), np.float64), np.asarray(csr.diagonal(0), np.float64),
            np.asarray(csr.diagonal(1), np.float64), float(csr[0, n - 1]), float(csr[n - 1, 0]))


class _CyclicTridiagonalSolver:
    """Solves with ``M = F + p G`` (or M^T) for a cyclic tridiagonal pencil in O(n k).

    ``M = T + U C V^T`` with T the tridiagonal part, U = [e_0, e_{n-1}], V = [e_{n-1}, e_0]
    and C = diag(M[0, n-1], M[n-1, 0]) (the periodic corners); T is factored by LAPACK
    ``gttrf`` (partial pivoting) and the corners are corrected by Sherman-Morrison-Woodbury:
    ``M^-1 r = y - Z (I + C V^T Z)^-1 C V^T y`` with ``y = T^-1 r``, ``Z = T^-1 U``, and
    ``M^-T r`` alike with T^T, U and V swapped. ``factor`` returns False (the caller then takes
    the sparse LU) when T is singular or the 2 x 2 capacitance matrix is ill-conditioned.
    """

    def __init__(self, F_diagonals, G_diagonals, n: int):
        self.F, self.G, self.n = F_diagonals, G_diagonals, n

    def factor(self, p: complex, dtype) -> bool:
        coefficient = p.real if dtype == np.float64 else complex(p)
        dl, d, du, a, b = (f + coefficient * g for f, g in zip(self.F, self.G, strict=True))
        gttrf, self.gttrs = scipy.linalg.get_lapack_funcs(
            ("gttrf", "gttrs"), dtype=np.dtype(dtype))
        *self.lu, info = gttrf(np.asarray(dl, dtype), np.asarray(d, dtype), np.asarray(du, dtype))
        if info != 0:
            return False
        self.corners = np.array([a, b], dtype)
        self.periodic = a != 0 or b != 0
        self.capacitance = {}
        if self.periodic:
            n = self.n
            U = np.zeros((n, 2), dtype, order="F")
            U[0, 0] = U[n - 1, 1] = 1.0
            Z = self._tri(U, "N")  # T^-1 U
            picked = Z[[n - 1, 0]]  # V^T T^-1 U; its transpose is U^T T^-T V
            for trans, P in (("N", picked), ("T", picked.T)):
                # M = T + U C V^T and M^T = T^T + V C U^T
                small = np.eye(2) + self.corners[:, None] * P
                if not np.isfinite(small).all() or np.linalg.cond(small) > 1e8:
                    return False
                self.capacitance[trans] = [Z if trans == "N" else None, np.linalg.inv(small)]
        return True

    def solve_compiled(self, p: complex, dtype, rhs: np.ndarray,
                       transpose: bool) -> np.ndarray | None:
        """M⁻¹ rhs (or M⁻ᵀ rhs) by the compiled Thomas solve (``systems.compiled``), all
        columns of rhs (n, k) in one sweep, no factorization kept; None where it declines (M
        not diagonally dominant, a tiny pivot or corner correction): then use ``factor``."""
        coefficient = p.real if dtype == np.float64 else complex(p)
        dl, d, du, a, b = (f + coefficient * g for f, g in zip(self.F, self.G, strict=True))
        lo, up = np.empty(self.n, dtype), np.empty(self.n, dtype)
        lo[0], lo[1:], up[:-1], up[-1] = a, dl, du, b  # CyclicTridiagonal's layout
        if transpose:
            lo, up = np.roll(up, 1), np.roll(lo, -1)
        out = np.empty(rhs.shape, dtype)
        status = compiled.cyclic_solve(lo, np.asarray(d, dtype), up, np.ascontiguousarray(rhs),
                                       out, np.empty((2, self.n), dtype))
        return out if status == 0 else None

    def _tri(self, rhs: np.ndarray, trans: str) -> np.ndarray:
        x, info = self.gttrs(*self.lu, rhs, trans=trans)
        if info != 0:  # only for an illegal argument
            raise RuntimeError(f"gttrs failed with info {info}")
        return x

    def solve(self, rhs: np.ndarray, transpose: bool) -> np.ndarray:
        trans = "T" if transpose else "N"
        y = self._tri(np.asfortranarray(rhs), trans)
        if self.periodic:
            n = self.n
            if self.capacitance[trans][0] is None:  # T^-T V, on the first transposed solve
                V = np.zeros((n, 2), y.dtype, order="F")
                V[n - 1, 0] = V[0, 1] = 1.0
                self.capacitance[trans][0] = self._tri(V, trans)
            Z, inverse = self.capacitance[trans]
            picked = y[[n - 1, 0]] if trans == "N" else y[[0, n - 1]]
            y -= Z @ (inverse @ (self.corners[:, None] * picked))
        return y


class _ShiftedSolver:
    """Solves with ``F + p G`` or its transpose (complex only for a complex p or right-hand
    side); the factorization of the latest shift is kept, so both Gramians of a BT share it.

    A cyclic tridiagonal pencil (all nonzeros of F and G on the main, first sub- and
    superdiagonals and the corners (0, n-1), (n-1, 0), e.g. a periodic 1-D FE model) is solved
    in O(n k) per shift by ``_CyclicTridiagonalSolver`` (with numba installed, by its compiled
    Thomas solve where the matrix is diagonally dominant: ~3x faster at n = 10⁶, eliminating
    afresh in each call instead of keeping a factorization); any other one by a sparse LU
    (``splu``) per shift. ``fast_path=False`` forces the sparse LU.
    """

    def __init__(self, F, G, fast_path: bool = True):
        self.F, self.G = F, G
        self.shift, self.lu = None, None
        self.cyclic = None
        n = F.shape[0]
        if fast_path and n >= 3:
            diagonals = _cyclic_diagonals(F, n), _cyclic_diagonals(G, n)
            if diagonals[0] is not None and diagonals[1] is not None:
                self.cyclic = _CyclicTridiagonalSolver(*diagonals, n)

    def _factor(self, p: complex, dtype):
        key = (p, dtype)
        if key != self.shift:
            self.lu = None
            if self.cyclic is not None and self.cyclic.factor(p, dtype):
                self.lu = self.cyclic
            else:
                M = self.F + (p.real if dtype == np.float64 else complex(p)) * self.G
                try:
                    self.lu = scipy.sparse.linalg.splu(M.tocsc())
                except RuntimeError as exc:
                    raise ValueError(
                        f"A + p E is singular for the shift p = {p:.6g}: {exc}"
                    ) from exc
            self.shift = key
        return self.lu

    def __call__(self, p: complex, rhs: np.ndarray, transpose: bool = False) -> np.ndarray:
        dtype = np.complex128 if p.imag != 0 or np.iscomplexobj(rhs) else np.float64
        rhs = np.asarray(rhs, dtype=dtype)
        if self.cyclic is not None and compiled.available():
            out = self.cyclic.solve_compiled(p, dtype, rhs, transpose)
            if out is not None:
                return out
        lu = self._factor(p, dtype)
        if isinstance(lu, _CyclicTridiagonalSolver):
            return lu.solve(rhs, transpose)
        return lu.solve(rhs, trans="T" if transpose else "N")

    @property
    def uses_fast_path(self) -> bool:
        """Whether the pencil was recognized as cyclic tridiagonal."""
        return self.cyclic is not None


@dataclass(frozen=True)
class SpectralProjector:
    """``Pi_r = I - Vr (Wl^T G Vr)^-1 Wl^T G`` and ``Pi_l = I - G Vr (Wl^T G Vr)^-1 Wl^T``.

    Vr, Wl (n, k): right and left eigenvector bases of the pencil (F, G) for the eigenvalues
    taken out (the deflated ones). Each application costs O(n k).
    """

    Vr: np.ndarray
    WlG: np.ndarray  # (k, n) = Wl^T G
    GVr: np.ndarray  # (n, k) = G Vr
    Wl: np.ndarray
    inner: np.ndarray  # LU of (Wl^T G Vr)

    @classmethod
    def build(cls, Vr, Wl, G) -> SpectralProjector:
        GVr = np.asarray(G @ Vr)
        WlG = np.asarray(G.T @ Wl).T
        M = Wl.T @ GVr
        if np.linalg.cond(M) > 1e10:
            raise ValueError(
                "deflation bases are not biorthogonalizable: Wm^T E Vm is singular "
                f"(condition {np.linalg.cond(M):.3g})"
            )
        return cls(Vr, WlG, GVr, Wl, scipy.linalg.lu_factor(M))

    def right(self, X: np.ndarray) -> np.ndarray:
        """Pi_r X."""
        return X - self.Vr @ scipy.linalg.lu_solve(self.inner, self.WlG @ X)

    def left(self, X: np.ndarray) -> np.ndarray:
        """Pi_l X."""
        return X - self.GVr @ scipy.linalg.lu_solve(self.inner, self.Wl.T @ X)


def _deflation(deflation, F, G, transpose: bool) -> SpectralProjector | None:
    if deflation is None:
        return None
    try:
        Vm, Wm = deflation
    except (TypeError, ValueError) as exc:
        raise ValueError("deflation must be a pair (Vm, Wm) of (n, k) arrays") from exc
    n = F.shape[0]
    Vm, Wm = _columns(Vm, "deflation Vm", n), _columns(Wm, "deflation Wm", n)
    if Vm.shape != Wm.shape:
        raise ValueError(f"deflation Vm and Wm must have equal shapes, got {Vm.shape}, {Wm.shape}")
    # the right eigenvectors of (A^T, E^T) are the left ones of (A, E)
    return SpectralProjector.build(Wm, Vm, G) if transpose else SpectralProjector.build(Vm, Wm, G)


def _ritz_shifts(F, G, basis: np.ndarray) -> np.ndarray:
    """Stable Ritz values of (F, G) on range(basis), one of each conjugate pair (Im >= 0),
    ordered by decreasing |Re|; empty when none is stable."""
    Q = orthonormal_basis(basis)
    if Q.shape[1] == 0:
        return np.zeros(0, complex)
    theta = scipy.linalg.eigvals(Q.T @ np.asarray(F @ Q), Q.T @ np.asarray(G @ Q))
    theta = theta[np.isfinite(theta)]
    scale = np.abs(theta).max(initial=0.0)
    theta = theta[(theta.real < -1e3 * _EPS * scale) & (theta.imag >= 0)]
    return theta[np.argsort(theta.real)]


def _real_block(V: np.ndarray) -> np.ndarray:
    return V.real if not np.iscomplexobj(V) else np.hstack([V.real, V.imag])


# --- LR-ADI ---------------------------------------------------------------------------------


def lyapunov_lr_adi(
    A, B, *, E=None, transpose: bool = False, tol: float = 1e-10, max_iter: int = 300,
    shifts="projection", deflation=None, compress_tol: float | None = 1e-8,
) -> LowRankFactor:
    """Low-rank factor of the solution of ``A X E^T + E X A^T + B B^T = 0`` by LR-ADI.

    ``transpose=True`` solves ``A^T X E + E^T X A + B B^T = 0`` (pass ``C^T`` as B for the
    observability Gramian).

    Parameters
    ----------
    A, E : (n, n) scipy.sparse or dense; the pencil must be stable (or deflated). E None = I.
    B : (n, m) dense right-hand-side factor.
    tol : stop when ``||W_k^T W_k||_2 / ||B^T B||_2 <= tol`` (W_k the residual factor).
    max_iter : largest number of shifted solves; on reaching it a ReductionWarning is issued and
        the factor returned with ``converged=False``.
    shifts : "projection" (module docstring) or an array of shifts with Re < 0, cycled; a
        complex p stands for the pair (p, conj p), one real double step (entries with Im < 0
        are ignored).
    deflation : optional (Vm, Wm), (n, k) right/left eigenvector bases of eigenvalues of (A, E)
        to be taken out (marginal ones, as the Burgers mean mode). Then the stable part is solved:
        B is replaced by ``Pi_l B`` and each ADI block projected by ``Pi_r`` (see
        ``SpectralProjector``), so ``Z`` spans a subspace with ``Wm^T E Z = 0`` (for
        ``transpose=True``: ``Vm^T E^T Z = 0``). A is never shifted.
    compress_tol : relative singular-value cut-off of the final ``compress_columns`` (None: off).

    Returns
    -------
    LowRankFactor with Z (n, k) real.
    """
    F, G = pencil(A, E, False)
    run = _AdiRun.start(F, G, _columns(B, "B", F.shape[0]), transpose, deflation)
    return _adi(F, G, [run], tol, max_iter, shifts, compress_tol)[0]


def gramian_factors_lr_adi(
    A, B, C, *, E=None, tol: float = 1e-10, max_iter: int = 300, shifts="projection",
    deflation=None, compress_tol: float | None = 1e-8,
) -> tuple[LowRankFactor, LowRankFactor]:
    """Both Gramian factors of ``E x' = A x + B u, y = C x`` by LR-ADI with shared shifts.

    ``A P E^T + E P A^T + B B^T = 0`` and ``A^T Q E + E^T Q A + C^T C = 0`` run in lockstep:
    one factorization of ``A + p E`` per shift serves both (the second solves with its
    transpose), which halves the factorizations, the dominant cost for large n with a sparse
    LU. Projection shifts come from the latest blocks of both. B (n, m), C (p, n); the other
    parameters as in ``lyapunov_lr_adi`` (``deflation`` = (Vm, Wm) of (A, E), used for both).
    Each factor stops at its own tolerance.

    Returns
    -------
    (controllability factor, observability factor), LowRankFactors.
    """
    F, G = pencil(A, E, False)
    n = F.shape[0]
    runs = [_AdiRun.start(F, G, _columns(B, "B", n), False, deflation),
            _AdiRun.start(F, G, _rows(C, "C", n).T, True, deflation)]
    return tuple(_adi(F, G, runs, tol, max_iter, shifts, compress_tol))


@dataclass
class _AdiRun:
    """State of one LR-ADI iteration on the pencil (F, G), or its transpose."""

    G: object  # G or G^T: the pencil's own G
    transpose: bool
    projector: SpectralProjector | None
    W: np.ndarray
    rhs_norm: float
    blocks: list = field(default_factory=list)
    norms: list = field(default_factory=list)
    shifts: list = field(default_factory=list)
    converged: bool = False

    @classmethod
    def start(cls, F, G, H, transpose, deflation) -> _AdiRun:
        Fo, Go = (F.T.tocsc(), G.T.tocsc()) if transpose else (F, G)
        projector = _deflation(deflation, Fo, Go, transpose)
        if projector is not None:
            H = projector.left(H)
        rhs_norm = _gram_norm(H)
        return cls(Go, transpose, projector, H.copy(), rhs_norm, converged=rhs_norm == 0.0)

    def start_basis(self) -> np.ndarray:
        return self.W if self.projector is None else self.projector.right(self.W)

    def step(self, solve, p: complex, tol: float) -> np.ndarray:
        """One (double) step with shift p; returns the solve V the shifts learn from."""
        V = solve(p, self.W, self.transpose)
        if self.projector is not None:
            V = self.projector.right(V)
        block, self.W = _adi_step(p, V, self.W, self.G)
        self.blocks.append(block)
        self.shifts.append(p)
        self.norms.append(_gram_norm(self.W) / self.rhs_norm)
        self.converged = self.norms[-1] <= tol
        return V

    def result(self, compress_tol) -> LowRankFactor:
        Z = _assemble(self.blocks, compress_tol) if self.blocks else np.zeros((self.W.shape[0], 0))
        return LowRankFactor(
            Z, np.array(self.norms), len(self.shifts), np.array(self.shifts, complex),
            self.converged,
        )


def _adi(F, G, runs, tol, max_iter, shifts, compress_tol) -> list[LowRankFactor]:
    """Step every unconverged run with the shared shift schedule; factors in the same order."""
    tol = check_positive(tol, "tol")
    max_iter = _count(max_iter, "max_iter")
    active = [run for run in runs if not run.converged]
    if active:
        start = np.hstack([run.start_basis() for run in active])
        schedule = _ShiftSchedule(F, G, shifts, start)
        solve = _ShiftedSolver(F, G)
    steps = 0
    while active and steps < max_iter:
        p = schedule.next()
        schedule.observe([run.step(solve, p, tol) for run in active])
        active = [run for run in active if not run.converged]
        steps += 1
    for run in active:
        warn_at_caller(
            f"LR-ADI did not reach tol={tol:g} in {max_iter} steps (residual "
            f"{run.norms[-1]:.3g}); is the pencil stable, or are its marginal eigenvalues "
            "deflated?",
            ReductionWarning)
    return [run.result(compress_tol) for run in runs]


def _assemble(blocks: list, compress_tol: float | None) -> np.ndarray:
    """The factor from its blocks (emptying the list to free them), compressed."""
    Z = np.hstack(blocks) if compress_tol is None else _compress_blocks(blocks, compress_tol)
    blocks.clear()
    return Z


def _adi_step(p: complex, V: np.ndarray, W: np.ndarray, G) -> tuple[np.ndarray, np.ndarray]:
    """One real step (p real) or the real double step of a pair (p, conj p): (Z block, new W)."""
    if p.imag == 0:
        V = V.real
        return np.sqrt(-2.0 * p.real) * V, W - 2.0 * p.real * np.asarray(G @ V)
    gamma, delta = 2.0 * np.sqrt(-p.real), p.real / p.imag
    Vr = V.real + delta * V.imag
    block = np.hstack([gamma * Vr, gamma * np.sqrt(delta**2 + 1.0) * V.imag])
    return block, W - 4.0 * p.real * np.asarray(G @ Vr)


class _ShiftSchedule:
    """Projection shifts, recomputed from the latest block when a batch is used up (the last
    batch is reused when the new one holds no stable value), or a cycled user array."""

    def __init__(self, F, G, shifts, start: np.ndarray):
        self.F, self.G, self.latest = F, G, None
        self.adaptive = isinstance(shifts, str)
        if self.adaptive:
            if shifts != "projection":
                raise ValueError(f"shifts must be 'projection' or an array, got {shifts!r}")
            self.batch = _ritz_shifts(F, G, start)
            if not self.batch.size:
                raise ValueError(
                    "no stable Ritz value of (A, E) on span(B) to start LR-ADI: is the pencil "
                    "stable, or are its marginal eigenvalues deflated?"
                )
        else:
            arr = np.atleast_1d(np.asarray(shifts, dtype=complex))
            if arr.ndim != 1 or arr.size == 0 or not (arr.real < 0).all():
                raise ValueError("shifts must be 'projection' or a 1-D array with all Re < 0")
            self.batch = arr[arr.imag >= 0]  # a pair (p, conj p) is one double step
        self.queue = list(self.batch)

    def next(self) -> complex:
        if not self.queue:
            if self.adaptive:
                latest = np.hstack([_real_block(V) for V in self.latest])
                fresh = _ritz_shifts(self.F, self.G, latest)
                self.batch = fresh if fresh.size else self.batch
            self.queue = list(self.batch)
        return complex(self.queue.pop(0))

    def observe(self, blocks: list) -> None:
        """The latest solves V (made real and stacked only when a new batch needs them)."""
        self.latest = blocks


def lyapunov_residual_norm(A, E, Z, B, *, transpose: bool = False) -> float:
    """``||A Z Z^T E^T + E Z Z^T A^T + B B^T||_2 / ||B^T B||_2`` without n x n matrices.

    ``transpose=True``: the residual of ``A^T X E + E^T X A + B B^T``. Z (n, k), B (n, m).
    The residual is ``U M U^T`` with ``U = [F Z, G Z, B]``; with ``U = Q T`` its 2-norm is that
    of the small ``T M T^T`` (O(n (2k + m)^2)).
    """
    F, G = pencil(A, E, transpose)
    n = F.shape[0]
    Z, H = _columns(Z, "Z", n), _columns(B, "B", n)
    k, m = Z.shape[1], H.shape[1]
    U = np.hstack([np.asarray(F @ Z), np.asarray(G @ Z), H])
    M = np.zeros((2 * k + m,) * 2)
    M[:k, k:2 * k] = M[k:2 * k, :k] = np.eye(k)
    M[2 * k:, 2 * k:] = np.eye(m)
    return _small_norm(U, M) / _gram_norm(H)


def _small_norm(U: np.ndarray, M: np.ndarray) -> float:
    """||U M U^T||_2 for U (n, j), symmetric M (j, j)."""
    T = np.linalg.qr(U, mode="r")
    return float(np.abs(np.linalg.eigvalsh(T @ M @ T.T)).max())


# --- RADI -----------------------------------------------------------------------------------


def _riccati_forms(A, B, C, E, R, transpose: bool):
    """(F, G, Q, H) of the F-form, R (weight of the quadratic term) folded into Q."""
    F, G = pencil(A, E, transpose)
    n = F.shape[0]
    B, C = _columns(B, "B", n), _rows(C, "C", n)
    if transpose:  # control: A^T X E + E^T X A - E^T X B R^-1 B^T X E + C^T C = 0
        quad, rhs = B, C.T
    else:  # filter: A X E^T + E X A^T - E X C^T R^-1 C X E^T + B B^T = 0
        quad, rhs = C.T, B
    L = np.linalg.cholesky(check_spd(R, "R", quad.shape[1]))
    return F, G, scipy.linalg.solve_triangular(L, quad.T, lower=True).T, rhs


def riccati_lr_radi(
    A, B, C, *, E=None, R=None, transpose: bool = False, tol: float = 1e-10,
    max_iter: int = 300, compress_tol: float | None = 1e-8,
) -> LowRankFactor:
    """Stabilizing low-rank Riccati solution ``X ~ Z Z^T`` by RADI.

    ``transpose=False`` (filter): ``A X E^T + E X A^T - E X C^T R^-1 C X E^T + B B^T = 0``;
    ``transpose=True`` (control): ``A^T X E + E^T X A - E^T X B R^-1 B^T X E + C^T C = 0``.

    Parameters
    ----------
    A, E : (n, n) scipy.sparse or dense (E None = I). A may be marginal or unstable.
    B : (n, m), C : (p, n) dense. R : SPD weight, (p, p) for the filter, (m, m) for the control
        form; identity when None.
    tol : stop when ``||R_k^T R_k||_2 / ||H^T H||_2 <= tol`` (H = B, resp. C^T; ``R_k R_k^T`` is
        the residual of the current iterate).

    Returns
    -------
    LowRankFactor with Z (n, k) and ``feedback`` K (``E X C^T R^-1/2`` resp. ``E^T X B R^-1/2``).

    Raises
    ------
    ValueError when RADI does not converge in max_iter steps or diverges, which it does when
    no stabilizing solution exists ((A, B) not stabilizable or (A, C) not detectable).
    """
    F, G, Q, H = _riccati_forms(A, B, C, E, R, transpose)
    tol = check_positive(tol, "tol")
    max_iter = _count(max_iter, "max_iter")
    n = F.shape[0]
    rhs_norm = _gram_norm(H)
    if rhs_norm == 0.0:
        z = np.zeros((n, 0))
        return LowRankFactor(z, np.zeros(0), 0, np.zeros(0, complex), True, np.zeros(Q.shape))
    solve = _ShiftedSolver(F, G)
    Res, K = H.copy(), np.zeros(Q.shape)
    blocks, norms, used, recent = [], [], [], [H]
    while len(used) < max_iter:
        s = _hamiltonian_shift(F, G, Q, K, Res, recent)
        pair = [s] if s.imag == 0 else [s, np.conj(s)]
        Zc = []
        for sigma in pair:
            V, Res, K = _radi_step(solve, sigma, Res, K, Q, G)
            Zc.append(V)
            used.append(sigma)
        Zc = np.hstack(Zc)
        if np.iscomplexobj(Zc):
            Res, K = Res.real, K.real
        blocks.append(_real_block(Zc))
        recent = (recent + [blocks[-1]])[-2:]
        norms.append(_gram_norm(Res) / rhs_norm)
        if not np.isfinite(norms[-1]) or norms[-1] > 1e12:
            break
        if norms[-1] <= tol:
            Z = _assemble(blocks, compress_tol)
            return LowRankFactor(Z, np.array(norms), len(used), np.array(used), True, K)
    raise ValueError(
        f"RADI did not converge: relative Riccati residual {norms[-1]:.3g} > tol={tol:g} after "
        f"{len(used)} steps; no stabilizing solution ((A, B) not stabilizable or (A, C) not "
        "detectable?) or max_iter too small"
    )


def _radi_step(solve, sigma: complex, Res, K, Q, G):
    """One RADI step: (factor block V Y^-1/2, new residual factor, new feedback)."""
    scale = np.sqrt(-2.0 * sigma.real)
    S = solve(sigma, np.hstack([Res, K]))  # (F + s G)^-1 [Res, K]
    SR, SK = S[:, :Res.shape[1]], S[:, Res.shape[1]:]
    # Sherman-Morrison-Woodbury for (F + s G - K Q^T)^-1 Res
    small = np.eye(Q.shape[1]) - Q.T @ SK
    V = scale * (SR + SK @ np.linalg.solve(small, Q.T @ SR))
    VQ = V.conj().T @ Q
    Y = np.eye(V.shape[1]) - (VQ @ VQ.conj().T) / (2.0 * sigma.real)
    L = np.linalg.cholesky(Y)
    Vt = scipy.linalg.solve_triangular(L, V.conj().T, lower=True).conj().T  # V L^-H
    GVt = np.asarray(G @ Vt)
    Lh_inv = scipy.linalg.solve_triangular(L, np.eye(L.shape[0]), lower=True)  # L^-1
    Res = Res + scale * GVt @ Lh_inv
    K = K + GVt @ (scipy.linalg.solve_triangular(L, VQ, lower=True))
    return Vt, Res, K


def _hamiltonian_shift(F, G, Q, K, Res, recent) -> complex:
    """Residual Hamiltonian shift: the stable eigenvalue of the residual equation's Hamiltonian,
    projected onto the latest blocks, with the largest X-part of its eigenvector."""
    U = orthonormal_basis(np.hstack(recent))
    Gp = U.T @ np.asarray(G @ U)
    Fp = U.T @ np.asarray(F @ U) - (U.T @ K) @ (Q.T @ U)
    Qp, Hp = U.T @ Q, np.linalg.solve(Gp, U.T @ Res)
    At = np.linalg.solve(Gp, Fp)  # closed loop of the projected residual equation
    k = At.shape[0]
    Ham = np.block([[At.T, -Qp @ Qp.T], [-Hp @ Hp.T, -At]])
    lam, vec = scipy.linalg.eig(Ham)
    stable = np.isfinite(lam) & (lam.real < 0)
    if not stable.any():
        raise ValueError(
            "RADI: the projected Hamiltonian has no stable eigenvalue (no stabilizing solution: "
            "(A, B) not stabilizable or (A, C) not detectable?)"
        )
    lam, vec = lam[stable], vec[:, stable]
    weight = np.linalg.norm(vec[k:], axis=0) / np.linalg.norm(vec, axis=0)
    s = complex(lam[np.argmax(weight)])
    return complex(s.real, 0.0) if abs(s.imag) <= 1e-8 * abs(s) else s


def riccati_residual_norm(
    A, B, C, Z, *, E=None, R=None, transpose: bool = False
) -> float:
    """Relative 2-norm of the Riccati residual of ``X = Z Z^T``, without n x n matrices.

    Filter (``transpose=False``): ``A X E^T + E X A^T - E X C^T R^-1 C X E^T + B B^T``, relative
    to ``||B^T B||_2``; control (``transpose=True``): ``A^T X E + E^T X A - E^T X B R^-1 B^T X E
    + C^T C``, relative to ``||C C^T||_2``. Z (n, k).
    """
    F, G, Q, H = _riccati_forms(A, B, C, E, R, transpose)
    Z = _columns(Z, "Z", F.shape[0])
    k, m = Z.shape[1], H.shape[1]
    ZQ = Z.T @ Q
    M = np.zeros((2 * k + m,) * 2)
    M[:k, k:2 * k] = M[k:2 * k, :k] = np.eye(k)
    M[k:2 * k, k:2 * k] = -ZQ @ ZQ.T
    M[2 * k:, 2 * k:] = np.eye(m)
    U = np.hstack([np.asarray(F @ Z), np.asarray(G @ Z), H])
    return _small_norm(U, M) / _gram_norm(H)
