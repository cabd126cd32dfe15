"""Compiled (numba) kernels of the O(n) backward-Euler Newton step, used when numba is installed
(``pip install torch-ilqr[fast]``); ``available()`` says whether they are.

* ``cyclic_solve``: a cyclic tridiagonal solve by the Thomas algorithm (no pivoting) with the
  Sherman–Morrison corner split of ``cyclic`` (the fast path of its one algorithm), all
  right-hand sides and the corner's column in one sweep (real or complex: the shifted solves
  of LR-ADI and RADI too).
  It refuses (returns 1) a matrix that is not row diagonally dominant, for which elimination
  without pivoting is not known to be stable (Higham, *Accuracy and Stability*, §9.6); the
  caller then uses LAPACK ``gtsv`` (partial pivoting).  12 ms against ~29 ms for ``gtsv`` in a
  rollout at n = 10⁶: the elimination's dependency chain has one division per row, no pivot tests.
* ``burgers_residual``: the Newton residual R and matrix S of Burgers' stencil with constant
  E − dt A = tridiag(ml, md, ml), and max|R|, in one pass (``BackwardEulerNewton._evaluate``'s
  formulas, see its ``_evaluate_scalar``); ``cyclic_matvec``: T x in one pass.

Single-threaded (no ``parallel=True``): they never change the process's thread settings.
Compiled on first use (~1 s per kernel and dtype), cached on disk where numba can write.
"""

from __future__ import annotations

import numpy as np

from torch_ilqr._internal import numba as _numba

# the corner correction is refused where |1 + vᵀz| <= CORNER_TOLERANCE (1 + |vᵀz|)
CORNER_TOLERANCE = 1e-8


@_numba.kernels
def _kernels(jit):

    @jit
    def cyclic_solve(lo, d, up, rhs, out, c, z):  # pragma: no cover - compiled
        n, k = rhs.shape
        beta, alpha = lo[0], up[n - 1]
        gamma = -d[0] if d[0] != 0 else -1.0
        # T = T' + w vᵀ: T' is T without its corners and with T'[0, 0] = d_0 − γ,
        # T'[n-1, n-1] = d_{n-1} − αβ/γ; w = γ e_0 + α e_{n-1}, v = e_0 + (β/γ) e_{n-1}.
        # Solve T' [Y | z] = [rhs | w] (forward elimination, then back substitution); T' is
        # row dominant when T is.
        dominant = abs(d[0]) >= abs(lo[0]) + abs(up[0])
        pivot = d[0] - gamma
        if pivot == 0:
            return 2
        inv = 1.0 / pivot
        c[0] = up[0] * inv
        for j in range(k):
            out[0, j] = rhs[0, j] * inv
        z[0] = gamma * inv
        for i in range(1, n):
            li = lo[i]
            dominant &= abs(d[i]) >= abs(li) + abs(up[i])
            pivot = d[i] - li * c[i - 1]
            w = 0.0
            if i == n - 1:
                pivot -= alpha * beta / gamma
                w = alpha
            if pivot == 0:
                return 2
            inv = 1.0 / pivot
            c[i] = up[i] * inv
            for j in range(k):
                out[i, j] = (rhs[i, j] - li * out[i - 1, j]) * inv
            z[i] = (w - li * z[i - 1]) * inv
        if not dominant:
            return 1
        for i in range(n - 2, -1, -1):
            ci = c[i]
            for j in range(k):
                out[i, j] -= ci * out[i + 1, j]
            z[i] -= ci * z[i + 1]
        ratio = beta / gamma
        vz = z[0] + ratio * z[n - 1]
        denominator = 1.0 + vz
        if abs(denominator) <= CORNER_TOLERANCE * (1.0 + abs(vz)):  # ill-conditioned correction
            return 2
        factors = (out[0] + ratio * out[n - 1]) / denominator
        for i in range(n):
            zi = z[i]
            for j in range(k):
                out[i, j] -= factors[j] * zi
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
    layout), rhs and out (n,) or (n, k) (row-major: all k columns in one sweep), real or
    complex; ``work`` (2, n) scratch of T's dtype; the inputs are kept.  Returns 0 on
    success, 1 when T is not row diagonally dominant (then use LAPACK), 2 when a pivot is zero
    or the corner correction is ill-conditioned (|1 + vᵀz| <= CORNER_TOLERANCE (1 + |vᵀz|));
    out is garbage unless 0."""
    vector = rhs.ndim == 1
    if vector:  # reshape, not [:, None]: a C-contiguous (n, 1) view compiles to tight loops
        rhs, out = rhs.reshape(-1, 1), out.reshape(-1, 1)
    return int(_kernels()[0](lo, d, up, rhs, out, work[0], work[1]))


def burgers_residual(y: np.ndarray, c0: np.ndarray, ml: float, md: float, k: float,
                     R: np.ndarray, S: np.ndarray) -> float:
    """Writes R (n,) and the Newton matrix's diagonals S (3, n) at y (n,) and returns max|R|
    (NaN if R has a NaN), for E − dt A = tridiag(ml, md, ml) and convection factor k."""
    return float(_kernels()[1](y, c0, ml, md, k, R, S[0], S[1], S[2]))


def cyclic_matvec(T: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = T x (n,) for the cyclic tridiagonal T (3, n) and x (n,)."""
    _kernels()[2](T[0], T[1], T[2], x, out)
