"""Shifted solves (F + p G) V = W of a sparse pencil: one sparse LU per shift, or the O(n k)
cyclic tridiagonal path; the spectral projector that deflates exactly kept modes; Ritz shifts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from torch_ilqr.reduction.factors import _EPS, _columns, orthonormal_basis
from torch_ilqr.systems import compiled, cyclic
from torch_ilqr.systems.cyclic import DIAG, LOWER, UPPER


def _cyclic_diagonals(M, n: int) -> np.ndarray | None:
    """The diagonals (3, n) of M (n, n) in ``CyclicTridiagonal``'s layout when all its nonzeros
    lie on the three cyclic diagonals (offset 0, +1, -1 mod n), else None."""
    coo = scipy.sparse.coo_array(M)
    nonzero = coo.data != 0
    offset = (coo.col[nonzero].astype(np.int64) - coo.row[nonzero]) % n
    if not np.isin(offset, (0, 1, n - 1)).all():
        return None
    csr = scipy.sparse.csr_array(M)
    out = np.zeros((3, n))
    out[LOWER, 1:], out[DIAG], out[UPPER, :-1] = (csr.diagonal(k) for k in (-1, 0, 1))
    out[LOWER, 0], out[UPPER, -1] = csr[0, n - 1], csr[n - 1, 0]
    return out


class _CyclicTridiagonalSolver:
    """Solves with ``M = F + p G`` (or Mᵀ) for a cyclic tridiagonal pencil in O(n k), by the
    one cyclic solver of ``systems.cyclic``: ``solve_compiled`` its compiled Thomas kernel (no
    factorization kept), ``factor`` + ``solve`` its LAPACK factor (``CyclicFactor``) of the
    latest shift.  ``F_diagonals``, ``G_diagonals`` (3, n) in ``CyclicTridiagonal``'s layout."""

    def __init__(self, F_diagonals: np.ndarray, G_diagonals: np.ndarray, n: int):
        self.F, self.G, self.n = F_diagonals, G_diagonals, n
        self.factored = None

    def diagonals(self, p: complex, dtype) -> np.ndarray:
        """The diagonals (3, n) of F + p G (p's real part for a real dtype)."""
        coefficient = p.real if dtype == np.float64 else complex(p)
        return (self.F + coefficient * self.G).astype(dtype)

    def factor(self, p: complex, dtype) -> bool:
        """Factors F + p G; False (the caller then takes the sparse LU) when it is singular
        or its corner correction ill-conditioned."""
        try:
            self.factored = cyclic.CyclicFactor(self.diagonals(p, dtype))
        except cyclic.SingularCyclicMatrix:
            return False
        return True

    def solve_compiled(self, p: complex, dtype, rhs: np.ndarray,
                       transpose: bool) -> np.ndarray | None:
        """M⁻¹ rhs (or M⁻ᵀ rhs) by the compiled Thomas solve, all columns of rhs (n, k) in one
        sweep; None where it declines (M not diagonally dominant, a tiny pivot or corner
        correction): then use ``factor``."""
        T = self.diagonals(p, dtype)
        if transpose:
            T = cyclic.transposed_diagonals(T)
        out = np.empty(rhs.shape, dtype)
        status = compiled.cyclic_solve(T[0], T[1], T[2], np.ascontiguousarray(rhs, dtype), out,
                                       np.empty((2, self.n), dtype))
        return out if status == 0 else None

    def solve(self, rhs: np.ndarray, transpose: bool) -> np.ndarray:
        """M⁻¹ rhs (or M⁻ᵀ rhs) with the factor of the latest ``factor`` call."""
        return self.factored.solve(rhs, transpose)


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
