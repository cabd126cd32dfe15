"""Compiled (numba) kernels of the O(n) backward-Euler Newton step, used when numba is installed
(``pip install torch-ilqr[fast]``); ``available()`` says whether they are.

* ``cyclic_solve``: one cyclic tridiagonal solve by the Thomas algorithm (no pivoting) with the
  Sherman–Morrison corner split of ``cyclic._corner_split``, both right-hand sides in one sweep.
  It refuses (returns 1) a matrix that is not row diagonally dominant, for which elimination
  without pivoting is not known to be stable (Higham, *Accuracy and Stability*, §9.6); the
  caller then uses LAPACK ``gtsv`` (partial pivoting).  About 3x faster than ``gtsv`` at
  n = 10⁶: the elimination's dependency chain has one division per row and no pivot tests.
* ``burgers_residual``: the Newton residual R and matrix S of Burgers' stencil with constant
  E − dt A = tridiag(ml, md, ml), and max|R|, in one pass (``BackwardEulerNewton._evaluate``'s
  formulas, see its ``_evaluate_scalar``); ``cyclic_matvec``: T x in one pass.

Single-threaded (no ``parallel=True``): they never change the process's thread settings.
Compiled on first use (~1 s per kernel and dtype), cached on disk where numba can write.
"""

from __future__ import annotations

from functools import cache

import numpy as np


@cache
def _kernels():
    try:
        import numba
    except ImportError:
        return None
    jit = numba.njit(cache=True, nogil=True, error_model="numpy")

    @jit
    def cyclic_solve(lo, d, up, rhs, out, c, z):  # pragma: no cover - compiled
        n = d.shape[0]
        beta, alpha = lo[0], up[n - 1]
        gamma = -d[0] if d[0] != 0 else -1.0
        # T = T' + w vᵀ: T' is T without its corners and with T'[0, 0] = d_0 − γ,
        # T'[n-1, n-1] = d_{n-1} − αβ/γ; w = γ e_0 + α e_{n-1}, v = e_0 + (β/γ) e_{n-1}.
        # Solve T' [y | z] = [rhs | w]; T' is row dominant when T is.
        dominant = abs(d[0]) >= abs(lo[0]) + abs(up[0])
        pivot = d[0] - gamma
        if pivot == 0:
            return 2
        inv = 1.0 / pivot
        c[0] = up[0] * inv
        out[0] = rhs[0] * inv
        z[0] = gamma * inv
        for i in range(1, n):
            dominant &= abs(d[i]) >= abs(lo[i]) + abs(up[i])
            diag = d[i] - alpha * beta / gamma if i == n - 1 else d[i]
            pivot = diag - lo[i] * c[i - 1]
            if pivot == 0:
                return 2
            inv = 1.0 / pivot
            c[i] = up[i] * inv
            out[i] = (rhs[i] - lo[i] * out[i - 1]) * inv
            z[i] = ((alpha if i == n - 1 else 0.0) - lo[i] * z[i - 1]) * inv
        if not dominant:
            return 1
        for i in range(n - 2, -1, -1):
            out[i] -= c[i] * out[i + 1]
            z[i] -= c[i] * z[i + 1]
        ratio = beta / gamma
        denominator = 1.0 + z[0] + ratio * z[n - 1]
        if denominator == 0:
            return 2
        factor = (out[0] + ratio * out[n - 1]) / denominator
        for i in range(n):
            out[i] -= factor * z[i]
        return 0

    @jit
    def burgers_residual(y, c0, ml, md, k, R, Sl, Sd, Su):  # pragma: no cover - compiled
        # d = prev − next, s = prev + here + next, t = ml − k d:
        # R = (md − ml) here + s t − c0, S = [t − k s, t + (md − ml), t + k s]
        n = y.shape[0]
        big = 0.0
        nan = False
        for i in range(n):
            prev = y[i - 1] if i > 0 else y[n - 1]
            nxt = y[i + 1] if i < n - 1 else y[0]
            here = y[i]
            s = prev + here + nxt
            t = ml - k * (prev - nxt)
            r = (md - ml) * here + s * t - c0[i]
            R[i] = r
            Sl[i] = t - k * s
            Sd[i] = t + (md - ml)
            Su[i] = t + k * s
            if r != r:
                nan = True
            elif abs(r) > big:
                big = abs(r)
        return np.nan if nan else big

    @jit
    def cyclic_matvec(lo, d, up, x, out):  # pragma: no cover - compiled
        n = d.shape[0]
        out[0] = lo[0] * x[n - 1] + d[0] * x[0] + up[0] * x[1]
        for i in range(1, n - 1):
            out[i] = lo[i] * x[i - 1] + d[i] * x[i] + up[i] * x[i + 1]
        out[n - 1] = lo[n - 1] * x[n - 2] + d[n - 1] * x[n - 1] + up[n - 1] * x[0]

    return cyclic_solve, burgers_residual, cyclic_matvec


def available() -> bool:
    """True when numba is importable (the kernels compile on their first call)."""
    return _kernels() is not None


def cyclic_solve(lo: np.ndarray, d: np.ndarray, up: np.ndarray, rhs: np.ndarray,
                 out: np.ndarray, work: np.ndarray) -> int:
    """out = T⁻¹ rhs for the cyclic tridiagonal T = [lo, d, up] (n,) each (``CyclicTridiagonal``'s
    layout), one dtype; ``work`` (2, n) scratch; the inputs are kept.  Returns 0 on
    success, 1 when T is not row diagonally dominant (then use LAPACK), 2 when a pivot or the
    corner correction is zero (T singular); out is garbage unless 0."""
    return int(_kernels()[0](lo, d, up, rhs, out, work[0], work[1]))


def burgers_residual(y: np.ndarray, c0: np.ndarray, ml: float, md: float, k: float,
                     R: np.ndarray, S: np.ndarray) -> float:
    """Writes R (n,) and the Newton matrix's diagonals S (3, n) at y (n,) and returns max|R|
    (NaN if R has a NaN), for E − dt A = tridiag(ml, md, ml) and convection factor k."""
    return float(_kernels()[1](y, c0, ml, md, k, R, S[0], S[1], S[2]))


def cyclic_matvec(T: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = T x (n,) for the cyclic tridiagonal T (3, n) and x (n,)."""
    _kernels()[2](T[0], T[1], T[2], x, out)
