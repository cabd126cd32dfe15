"""Shifted solves (F + p G) V = W of a sparse pencil: one sparse LU per shift, or the O(n k)
cyclic tridiagonal path; the spectral projector that deflates exactly kept modes; Ritz shifts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from torch_ilqr.reduction.factors import _EPS, _columns, orthonormal_basis
from torch_ilqr.systems import compiled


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
