"""Periodic (cyclic) tridiagonal matrices: batched products and O(n) solves.

``CyclicTridiagonal`` holds a batch of matrices as their three diagonals (..., 3, n) and solves
with LAPACK ``gtsv`` per member plus a Sherman–Morrison correction for the two periodic corners;
``CyclicFactor`` factors one matrix once (``gttrf``) for repeated solves (mass matrices);
``solve_cyclic_destroying`` is the in-place, copy-free solve of the backward-Euler Newton loop.
The LAPACK calls run in NumPy on the CPU (tensors elsewhere are copied there and back).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import torch
from torch import Tensor

from torch_ilqr._internal.validation import to_numpy

LOWER, DIAG, UPPER = 0, 1, 2


def _neighbour_views(x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(x_{i-1}, x_i, x_{i+1}) (..., n) each, periodic, from one padded copy of x."""
    xp = torch.cat([x[..., -1:], x, x[..., :1]], dim=-1)
    n = x.shape[-1]
    return xp[..., :n], x, xp[..., 2:]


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


def solve_cyclic_destroying(lo: np.ndarray, d: np.ndarray, up: np.ndarray, rhs: np.ndarray,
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
