"""Periodic (cyclic) tridiagonal matrices: batched products and O(n) solves.

``CyclicTridiagonal`` holds a batch of matrices as their three diagonals (..., 3, n) and solves
with LAPACK ``gtsv`` per member plus a Sherman–Morrison correction for the two periodic corners;
``CyclicFactor`` factors one matrix once (``gttrf``) for repeated solves (mass matrices);
``solve_cyclic_destroying`` is the in-place, copy-free solve of the backward-Euler Newton loop;
``solve_cyclic`` solves one matrix (or its transpose) with the compiled Thomas kernel of
``systems.compiled`` as the fast path (the shifted solves of ``reduction`` call it).  All of
them are one algorithm, the corner split below.  The LAPACK calls run in NumPy on the CPU
(tensors elsewhere are copied there and back).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import torch
from torch import Tensor

from torch_ilqr._internal.validation import to_numpy
from torch_ilqr.systems import compiled
from torch_ilqr.systems.compiled import CORNER_TOLERANCE

LOWER, DIAG, UPPER = 0, 1, 2


def _neighbour_views(x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(x_{i-1}, x_i, x_{i+1}) (..., n) each, periodic, from one padded copy of x."""
    xp = torch.cat([x[..., -1:], x, x[..., :1]], dim=-1)
    n = x.shape[-1]
    return xp[..., :n], x, xp[..., 2:]


class SingularCyclicMatrix(ValueError):
    """A cyclic tridiagonal matrix that the corner split cannot solve with: singular, or its
    corner correction ill-conditioned."""


# The one algorithm for T_cyc x = b (every solve below, and the compiled Thomas kernel of
# ``systems.compiled``): the Sherman–Morrison split T_cyc = T + w vᵀ, T tridiagonal (no
# corners) with T[0, 0] = d_0 − γ and T[n-1, n-1] = d_{n-1} − αβ/γ, where β = T_cyc[0, n-1],
# α = T_cyc[n-1, 0], γ = −d_0 (or −1 if that is 0), w = γ e_0 + α e_{n-1},
# v = e_0 + (β/γ) e_{n-1}.  Then x = y − z (vᵀy)/(1 + vᵀz) with T [y | z] = [b | w]; and
# T_cycᵀ = Tᵀ + v wᵀ, so x = y − z (wᵀy)/(1 + wᵀz) with Tᵀ [y | z] = [b | v].
# The correction is refused where |1 + ·ᵀz| <= CORNER_TOLERANCE (1 + |·ᵀz|).


def _split_corners_in_place(lo: np.ndarray, d: np.ndarray, up: np.ndarray):
    """Turns d (n,) into T's diagonal (the split above) in place and returns the corner
    vectors' two nonzeros, ((w_0, w_{n-1}), (v_0, v_{n-1})); lo, up (n,) in
    ``CyclicTridiagonal``'s layout (lo[0], up[-1] the corners) are only read."""
    beta, alpha = lo[0], up[-1]
    gamma = -d[0] if d[0] != 0 else -1.0
    d[0] -= gamma
    d[-1] -= alpha * beta / gamma
    return (gamma, alpha), (1.0, beta / gamma)


def _corner_split(diagonals: np.ndarray):
    """The split of one cyclic tridiagonal matrix (3, n), real or complex: (dl, d, du) of T
    ((n-1,), (n,), (n-1,), new arrays) and the corner vectors' nonzeros (w_ends, v_ends)."""
    lower, diag, upper = diagonals
    d = diag.copy()
    w_ends, v_ends = _split_corners_in_place(lower, d, upper)
    return lower[1:].copy(), d, upper[:-1].copy(), w_ends, v_ends


def _end_vector(ends, n: int, dtype) -> np.ndarray:
    """The (n, 1) column with ends[0] at row 0 and ends[1] at row n-1."""
    out = np.zeros((n, 1), dtype)
    out[0, 0], out[-1, 0] = ends
    return out


def _capacitance(z: np.ndarray, ends):
    """1 + uᵀz for z (n,) and u = ends[0] e_0 + ends[1] e_{n-1}; None where the corner
    correction it divides by is ill-conditioned."""
    uz = ends[0] * z[0] + ends[1] * z[-1]
    return 1.0 + uz if abs(1.0 + uz) > CORNER_TOLERANCE * (1.0 + abs(uz)) else None


def _sherman_morrison(y: np.ndarray, z: np.ndarray, ends) -> np.ndarray | None:
    """y − z (uᵀy)/(1 + uᵀz) for y (n, k), z (n,) or (n, 1) and u = ends[0] e_0 + ends[1]
    e_{n-1}; None where the correction is ill-conditioned."""
    z = z.reshape(-1)
    capacitance = _capacitance(z, ends)
    if capacitance is None:
        return None
    return y - z[:, None] * ((ends[0] * y[0] + ends[1] * y[-1]) / capacitance)


def _solve_one(diagonals: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """T_cyc⁻¹ rhs for one matrix (3, n) and rhs (n, k) by LAPACK ``gtsv`` (no factorization
    kept); NaN if T_cyc is singular or its corner correction ill-conditioned."""
    dl, d, du, w_ends, v_ends = _corner_split(diagonals)
    dtype = np.result_type(d, rhs)
    dl, d, du = (x.astype(dtype, copy=False) for x in (dl, d, du))
    (gtsv,) = scipy.linalg.get_lapack_funcs(("gtsv",), (d, rhs))
    b = np.concatenate([rhs, _end_vector(w_ends, len(d), dtype)], axis=1)
    *_, sol, info = gtsv(dl, d, du, b, overwrite_dl=1, overwrite_d=1, overwrite_du=1,
                         overwrite_b=1)
    x = _sherman_morrison(sol[:, :-1], sol[:, -1], v_ends) if info == 0 else None
    return np.full_like(rhs, np.nan) if x is None else x


def transposed_diagonals(diagonals: np.ndarray) -> np.ndarray:
    """The diagonals (3, n) of T_cycᵀ from those of T_cyc (3, n): l_i = u_{i-1}, u_i = l_{i+1}."""
    lo, d, up = diagonals
    return np.stack([np.roll(up, 1), d, np.roll(lo, -1)])


def solve_cyclic(diagonals: np.ndarray, rhs: np.ndarray, transpose: bool = False,
                 compiled_path: bool = True) -> np.ndarray:
    """T_cyc⁻¹ rhs (or T_cyc⁻ᵀ rhs) for one cyclic tridiagonal matrix ``diagonals`` (3, n)
    (``CyclicTridiagonal``'s layout) and rhs (n,) or (n, k), real or complex; O(n k).  The
    compiled Thomas kernel (numba installed, ``compiled_path``) where T_cyc is row diagonally
    dominant, else LAPACK (``CyclicFactor``, partial pivoting).  Raises SingularCyclicMatrix
    when T_cyc is singular or the corner correction ill-conditioned."""
    diagonals = np.asarray(diagonals)
    if diagonals.ndim != 2 or diagonals.shape[0] != 3 or diagonals.shape[1] < 3:
        raise ValueError(f"diagonals must have shape (3, n) with n >= 3, got {diagonals.shape}")
    n = diagonals.shape[1]
    if rhs.shape[0] != n or rhs.ndim not in (1, 2):
        raise ValueError(f"rhs must have shape ({n},) or ({n}, k), got {rhs.shape}")
    dtype = np.result_type(diagonals, rhs, np.float32)
    if compiled_path and compiled.available():
        T = transposed_diagonals(diagonals) if transpose else diagonals
        T = np.ascontiguousarray(T, dtype)
        out = np.empty(rhs.shape, dtype)
        if compiled.cyclic_solve(T[0], T[1], T[2], np.ascontiguousarray(rhs, dtype), out,
                                 np.empty((2, n), dtype)) == 0:
            return out
    x = CyclicFactor(diagonals.astype(dtype)).solve(rhs.reshape(n, -1), transpose)
    return x.reshape(rhs.shape).astype(dtype, copy=False)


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
        lo, d, up = to_numpy(self.diagonals)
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
        D = to_numpy(self.diagonals).reshape(-1, 3, n)
        R = to_numpy(rhs).reshape(-1, n, rhs.shape[-1])
        out = np.empty((D.shape[0], n, rhs.shape[-1]), dtype=R.dtype)
        for b in range(D.shape[0]):
            out[b] = _solve_one(D[b], R[0 if shared else b])
        return torch.from_numpy(out).reshape(*batch, n, rhs.shape[-1]).to(rhs.device)

    def solve_vec(self, b: Tensor) -> Tensor:
        """T⁻¹ b for b (*batch, n)."""
        return self.solve(b.unsqueeze(-1)).squeeze(-1)


class CyclicFactor:
    """One cyclic tridiagonal matrix (3, n), real or complex, factored once (LAPACK gttrf of
    the corner split) for repeated solves with it and its transpose.  Raises
    SingularCyclicMatrix when it is singular or its corner correction ill-conditioned."""

    def __init__(self, diagonals: np.ndarray):
        diagonals = np.asarray(diagonals)
        diagonals = diagonals.astype(np.result_type(diagonals, np.float64))
        dl, d, du, self._w, self._v = _corner_split(diagonals)
        gttrf, self._gttrs = scipy.linalg.get_lapack_funcs(("gttrf", "gttrs"), (d,))
        *self._lu, info = gttrf(dl, d, du)
        if info != 0:
            raise SingularCyclicMatrix("the cyclic tridiagonal matrix to factor is singular")
        n, self.dtype = len(d), d.dtype
        # T⁻¹ w for solves with T_cyc; Tᵀ⁻¹ v for its transpose (on the first one)
        self._z = {"N": self._raw(_end_vector(self._w, n, self.dtype), "N"), "T": None}
        if _capacitance(self._z["N"][:, 0], self._v) is None:
            raise SingularCyclicMatrix("the corner correction of the cyclic tridiagonal "
                                       "matrix is ill-conditioned")

    def _raw(self, b: np.ndarray, trans: str) -> np.ndarray:
        x, info = self._gttrs(*self._lu, b, trans=trans)
        if info != 0:  # only for an illegal argument
            raise RuntimeError(f"gttrs failed with info {info}")
        return x

    def solve(self, b: np.ndarray, transpose: bool = False) -> np.ndarray:
        """T_cyc⁻¹ b (or T_cyc⁻ᵀ b) for b (n, k); complex b needs a complex factor."""
        if np.iscomplexobj(b) and not np.iscomplexobj(self._z["N"]):  # a real factor
            return self.solve(b.real, transpose) + 1j * self.solve(b.imag, transpose)
        trans = "T" if transpose else "N"
        if self._z[trans] is None:
            self._z[trans] = self._raw(_end_vector(self._v, len(self._z["N"]), self.dtype), "T")
        x = _sherman_morrison(self._raw(np.asarray(b, self.dtype), trans), self._z[trans],
                              self._w if transpose else self._v)
        if x is None:
            raise SingularCyclicMatrix("the corner correction of the transposed cyclic "
                                       "tridiagonal matrix is ill-conditioned")
        return x


def solve_cyclic_destroying(lo: np.ndarray, d: np.ndarray, up: np.ndarray, rhs: np.ndarray,
                             work: np.ndarray, out: Tensor) -> bool:
    """out = T⁻¹ rhs for one cyclic tridiagonal T = [lo, d, up] (n,) each, float64; lo, d, up
    are overwritten (LAPACK gtsv in place), ``work`` is (2, n) C-contiguous scratch, ``out``
    an (n,) tensor.  The corner split of ``_split_corners_in_place``, without copies.
    Returns False (out = NaN) when T is singular or its corner correction ill-conditioned."""
    w_ends, v_ends = _split_corners_in_place(lo, d, up)
    work[0] = rhs
    work[1] = 0.0
    work[1, 0], work[1, -1] = w_ends
    (gtsv,) = scipy.linalg.get_lapack_funcs(("gtsv",), (d,))
    *_, sol, info = gtsv(lo[1:], d, up[:-1], work.T, overwrite_dl=1, overwrite_d=1,
                         overwrite_du=1, overwrite_b=1)
    y, z = sol[:, 0], sol[:, 1]
    capacitance = _capacitance(z, v_ends) if info == 0 else None
    if capacitance is None:
        out.fill_(float("nan"))
        return False
    factor = (v_ends[0] * y[0] + v_ends[1] * y[-1]) / capacitance
    if out.device.type == "cpu":
        torch.add(torch.from_numpy(y), torch.from_numpy(z), alpha=-float(factor), out=out)
    else:
        out.copy_(torch.from_numpy(y - factor * z))
    return True
