"""Compiled (numba) sequential solves for the time-parallel mode on a CPU: the LQ subproblem
with defects by the Riccati recursion, and linear recursions z_{t+1} = M_t z_t + c_t.

On a CPU the scans' O(log N) depth buys nothing: every combine (an n × n inverse and ~10
products, 34 torch calls) costs its dispatch at small n, and the scan does several times the
recursion's flops at any n.  The O(N) recursion as one compiled loop over (member, step) does
the same solve 7-27x faster at n = 2 to 101 (``benchmarks/bench_latency.py --lq``); from
n = BLAS_MIN_N its n³ and n²m products per step call BLAS (SciPy's, through ``np.dot``: its
threads follow OPENBLAS_NUM_THREADS / threadpoolctl).  Its forward sweep also returns the
step's model (``parallel_lqr.step_model``).  ``parallel_lqr.solve_lq`` and
``scan.affine_scan`` use these kernels under ``method="auto"`` for CPU tensors that do not
require grad, when numba is installed (``pip install torch-ilqr[fast]``).

Problem and shapes as ``torch_ilqr.parallel_lqr`` (half-cost convention):
  A (B, N, n, n), Bu (B, N, n, m), d, q (B, N, n), r (B, N, m), q_N (B, n);
  Q, Q_f (n, n) or (B, n, n); R (m, m), (B, m, m) or (B, N, m, m).
The loops are single-threaded; compiled on first use per dtype (~2 s), cached on disk where
numba can write.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from torch_ilqr import _numba
from torch_ilqr._sparse import ColumnPattern

# from this state size on, the products S A, S B, Bᵀ(S A), Aᵀ(S A) and Q_uxᵀK call BLAS
# (np.dot) in the kernel; below it loops are faster (no call overhead)
BLAS_MIN_N = 12


@_numba.kernels
def _kernels(jit):

    @_numba.inlined()
    def tmul(M, X, out, blas):  # pragma: no cover - compiled
        # out = Mᵀ X for dense M (n, k), X (n, p), out (k, p)
        if blas:
            np.dot(M.T, X, out)
            return
        out[:] = 0.0
        for i in range(M.shape[0]):
            for a in range(M.shape[1]):
                mia = M[i, a]
                for j in range(X.shape[1]):
                    out[a, j] += mia * X[i, j]

    @_numba.inlined()
    def sparse_tmul(ptr, row, Av, X, out):  # pragma: no cover - compiled
        # out = Aᵀ X for A (n, n) in CSC form, X (n, p): row j of out from column j of A
        for j in range(ptr.shape[0] - 1):
            out[j] = 0.0
            for p in range(ptr[j], ptr[j + 1]):
                v, rp = Av[p], row[p]
                for i in range(X.shape[1]):
                    out[j, i] += v * X[rp, i]

    @_numba.inlined()
    def riccati_step(S1, w, At, ptr, row, Av, Bt, Qb, Rt, qt, rt, shift, SA, SB, P, H0, Hx,
                     Y0, Yx, K, Quu, L, S0, s0, Gt):  # pragma: no cover - compiled
        # One step from the value (S1, costate w = s_{t+1} + S_{t+1} d_t): the gains
        # Gt = [k | K], S0 = sym(Q + AᵀSA + Yxᵀ K), s0 = q + Aᵀw + ½(Kᵀ Y0 + Yxᵀ k) where
        # Y = H (shift 0: the exact minimizer, then s0 = q + Aᵀw + Q_uxᵀ k) or Q_uu G + 2H
        # (the value of the shifted gains,
        # Tassa, Erez & Todorov 2012, eq. 11).  A dense (At) or, when ptr is not empty, in
        # CSC form: column j's entries Av[p] in rows row[p], p in ptr[j]:ptr[j+1].
        # Returns (Q_uu + shift positive definite, kᵀQ_u, kᵀQ_uu k).
        n, m = Bt.shape
        blas = n >= BLAS_MIN_N  # the n³ and n²m products by BLAS (np.dot), else as loops
        sparse = ptr.shape[0] > 0
        if sparse:  # P = Aᵀ S (S symmetric), then SA = Pᵀ
            sparse_tmul(ptr, row, Av, S1, P)
            SA[:] = P.T
        elif blas:
            np.dot(S1, At, SA)
        if blas:
            np.dot(S1, Bt, SB)
        else:  # (the inner loops run along contiguous rows: they vectorize)
            for i in range(n):
                SB[i] = 0.0
                if not sparse:
                    SA[i] = 0.0
                for l in range(n):
                    sil = S1[i, l]
                    if not sparse:
                        for j in range(n):
                            SA[i, j] += sil * At[l, j]
                    for c in range(m):
                        SB[i, c] += sil * Bt[l, c]
        # [Q_u | Q_ux] = [r + Bᵀw | BᵀSA]
        for a in range(m):
            acc = rt[a]
            for i in range(n):
                acc += Bt[i, a] * w[i]
            H0[a] = acc
        if sparse:  # Q_ux = (SB)ᵀ A over A's nonzeros
            for j in range(n):
                for a in range(m):
                    acc = 0.0
                    for p in range(ptr[j], ptr[j + 1]):
                        acc += Av[p] * SB[row[p], a]
                    Hx[a, j] = acc
        else:
            tmul(Bt, SA, Hx, blas)
        trace = 0.0
        for a in range(m):  # Q_uu = R + BᵀSB
            for c in range(m):
                acc = 0.5 * (Rt[a, c] + Rt[c, a])
                for i in range(n):
                    acc += Bt[i, a] * SB[i, c]
                Quu[a, c] = acc
            trace += Quu[a, a]
        add = shift * trace / m  # the relative Levenberg–Marquardt shift
        for a in range(m):  # Cholesky factor of Q_uu + add I, row by row (lower triangle)
            for c in range(a + 1):
                acc = 0.5 * (Quu[a, c] + Quu[c, a]) + (add if a == c else 0.0)
                for e in range(c):
                    acc -= L[a, e] * L[c, e]
                if c < a:
                    L[a, c] = acc / L[c, c]
                elif acc > 0.0:
                    L[a, a] = np.sqrt(acc)
                else:
                    return False, 0.0, 0.0
        for j in range(1 + n):  # G = −(Q_uu + add I)⁻¹ [Q_u | Q_ux]: forward, back substitution
            for a in range(m):
                acc = H0[a] if j == 0 else Hx[a, j - 1]
                for e in range(a):
                    acc -= L[a, e] * Gt[e, j]
                Gt[a, j] = acc / L[a, a]
            for a in range(m - 1, -1, -1):
                acc = Gt[a, j]
                for e in range(a + 1, m):
                    acc -= L[e, a] * Gt[e, j]
                Gt[a, j] = acc / L[a, a]
        Gt *= -1.0
        d1, d2 = 0.0, 0.0
        for a in range(m):
            d1 += Gt[a, 0] * H0[a]
            for c in range(m):
                d2 += Gt[a, 0] * Quu[a, c] * Gt[c, 0]
        exact = shift == 0.0
        if blas or not exact:
            K[:] = Gt[:, 1:]
        if not exact:
            for a in range(m):
                Y0[a] = 2.0 * H0[a]
                Yx[a] = 2.0 * Hx[a]
                for c in range(m):
                    qac = Quu[a, c]
                    Y0[a] += qac * Gt[c, 0]
                    for j in range(n):
                        Yx[a, j] += qac * K[c, j]
        Ux = Hx if exact else Yx
        if sparse:  # P = AᵀSA
            sparse_tmul(ptr, row, Av, SA, P)
        else:
            tmul(At, SA, P, blas)
        # s_t = q + Aᵀw + ½(Kᵀ Y0 + Yxᵀ k)
        s0[:] = qt
        if sparse:
            for j in range(n):
                acc = 0.0
                for p in range(ptr[j], ptr[j + 1]):
                    acc += Av[p] * w[row[p]]
                s0[j] += acc
        else:
            for l in range(n):
                wl = w[l]
                for i in range(n):
                    s0[i] += At[l, i] * wl
        for a in range(m):  # exact: Q_uxᵀ k, the same as ½(KᵀQ_u + Q_uxᵀ k) there
            if exact:
                ka = Gt[a, 0]
                for i in range(n):
                    s0[i] += Hx[a, i] * ka
            else:
                ya, ka = 0.5 * Y0[a], 0.5 * Gt[a, 0]
                for i in range(n):
                    s0[i] += K[a, i] * ya + Yx[a, i] * ka
        if blas:
            P += np.dot(Ux.T, K)
        else:
            for a in range(m):
                for i in range(n):
                    yai = Ux[a, i]
                    for j in range(n):
                        P[i, j] += yai * Gt[a, 1 + j]
        for i in range(n):
            for j in range(i + 1):
                v = 0.5 * (P[i, j] + P[j, i] + Qb[i, j] + Qb[j, i])
                S0[i, j] = v
                S0[j, i] = v
        return True, d1, d2

    @jit
    def workspace(n, m, like):  # pragma: no cover - compiled
        # SA, SB, P, H0, Hx, Y0, Yx, K, Quu, L of ``riccati_step``
        dt = like.dtype
        return (np.empty((n, n), dt), np.empty((n, m), dt), np.empty((n, n), dt),
                np.empty(m, dt), np.empty((m, n), dt), np.empty(m, dt), np.empty((m, n), dt),
                np.empty((m, n), dt), np.empty((m, m), dt), np.empty((m, m), dt))

    @jit
    def lq_sweep(A, Bu, d, Q, R, Qf, q, r, qN, Rm, S, s, G, dX, dU, ok, model):  # pragma: no cover
        Bn, N, n, m = Bu.shape
        SA, SB, P, H0, Hx, Y0, Yx, K, Quu, L = workspace(n, m, A)
        w = np.empty(n, A.dtype)
        dense, no_values = np.empty(0, np.int64), np.empty(0, A.dtype)
        for b in range(Bn):
            bq, bf, br = min(b, Q.shape[0] - 1), min(b, Qf.shape[0] - 1), min(b, R.shape[0] - 1)
            per_step = R.shape[1] > 1
            s[b, N] = qN[b]
            S[b, N] = Qf[bf]
            good = True
            for t in range(N - 1, -1, -1):
                St = S[b, t + 1]
                for i in range(n):
                    acc = s[b, t + 1, i]
                    for l in range(n):
                        acc += St[i, l] * d[b, t, l]
                    w[i] = acc  # s + S d
                Rt = R[br, t if per_step else 0]
                good, _, _ = riccati_step(St, w, A[b, t], dense, dense, no_values, Bu[b, t],
                                          Q[bq], Rt, q[b, t], r[b, t], 0.0, SA, SB, P, H0, Hx,
                                          Y0, Yx, K, Quu, L, S[b, t], s[b, t], G[b, t])
                if not good:
                    break
            if not good:  # not positive definite: no step (NaN where Q_uu itself was not finite)
                fill = 0.0 if np.isfinite(SB).all() and np.isfinite(Rt).all() else np.nan
                S[b] = fill
                s[b] = fill
                G[b] = fill
                dX[b] = fill
                dU[b] = fill
                model[b] = fill
                ok[b] = False
                continue
            # the forward sweep, and the step's model (``parallel_lqr.step_model``)
            dX[b, 0] = 0.0
            slope, curvature, costate = 0.0, 0.0, 0.0
            brm, per_step_m = min(b, Rm.shape[0] - 1), Rm.shape[1] > 1
            for t in range(N):
                Gt, xt, xn, ut = G[b, t], dX[b, t], dX[b, t + 1], dU[b, t]
                Rt = Rm[brm, t if per_step_m else 0]
                for a in range(m):
                    acc = Gt[a, 0]
                    for i in range(n):
                        acc += Gt[a, 1 + i] * xt[i]
                    ut[a] = acc
                    slope += r[b, t, a] * acc
                for a in range(m):
                    for c in range(m):
                        curvature += ut[a] * Rt[a, c] * ut[c]
                for i in range(n):
                    acc = d[b, t, i]
                    for j in range(n):
                        acc += A[b, t, i, j] * xt[j]
                    for a in range(m):
                        acc += Bu[b, t, i, a] * ut[a]
                    xn[i] = acc
                    slope += q[b, t, i] * xt[i]
                    for j in range(n):
                        curvature += xt[i] * Q[bq, i, j] * xt[j]
                Sn, sn = S[b, t + 1], s[b, t + 1]
                for i in range(n):
                    acc = sn[i]
                    for j in range(n):
                        acc += Sn[i, j] * xn[j]
                    costate = max(costate, abs(acc))
            xN = dX[b, N]
            for i in range(n):
                slope += qN[b, i] * xN[i]
                for j in range(n):
                    curvature += xN[i] * Qf[bf, i, j] * xN[j]
            model[b, 0], model[b, 1], model[b, 2] = slope, curvature, costate
            ok[b] = np.isfinite(G[b]).all() and np.isfinite(dX[b]).all() and \
                np.isfinite(dU[b]).all()


    @jit
    def riccati_sweep(A, ptr, row, Av, Bu, Q, R, Qf, q, r, qN, mu, G, d12, pd, finite
                      ):  # pragma: no cover - compiled
        Bn, N, n, m = Bu.shape
        sparse = ptr.shape[0] > 0
        SA, SB, P, H0, Hx, Y0, Yx, K, Quu, L = workspace(n, m, Bu)
        S1, S0 = np.empty((n, n), Bu.dtype), np.empty((n, n), Bu.dtype)
        s1, s0 = np.empty(n, Bu.dtype), np.empty(n, Bu.dtype)
        for b in range(Bn):
            bq, bf, br = min(b, Q.shape[0] - 1), min(b, Qf.shape[0] - 1), min(b, R.shape[0] - 1)
            per_step = R.shape[1] > 1
            Qfb = Qf[bf]
            for i in range(n):
                for j in range(n):
                    S1[i, j] = 0.5 * (Qfb[i, j] + Qfb[j, i])
            s1[:] = qN[b]
            good, d1, d2 = True, 0.0, 0.0
            for t in range(N - 1, -1, -1):
                Rt = R[br, t if per_step else 0]
                good, e1, e2 = riccati_step(S1, s1, A[0, 0] if sparse else A[b, t], ptr, row,
                                            Av[b, t] if sparse else Av[0, 0], Bu[b, t], Q[bq],
                                            Rt, q[b, t], r[b, t], mu[b], SA, SB, P, H0, Hx, Y0,
                                            Yx, K, Quu, L, S0, s0, G[b, t])
                if not good:
                    break
                d1 += e1
                d2 += e2
                S1, S0 = S0, S1
                s1, s0 = s0, s1
            if good:
                d12[b, 0], d12[b, 1] = d1, d2
                pd[b] = True
                finite[b] = np.isfinite(G[b]).all() and np.isfinite(d1 + d2)
            else:  # not positive definite: zero gains (NaN where Q_uu itself was not finite)
                fill = 0.0 if np.isfinite(SB).all() and np.isfinite(Rt).all() else np.nan
                G[b] = fill
                d12[b] = fill
                pd[b] = False
                finite[b] = fill == 0.0

    @jit
    def linear_recursion(M, c, z0, Z):  # pragma: no cover - compiled
        Bn, N, n = c.shape
        for b in range(Bn):
            for i in range(n):
                Z[b, 0, i] = z0[b, i]
            for t in range(N):
                for i in range(n):
                    acc = c[b, t, i]
                    for j in range(n):
                        acc += M[b, t, i, j] * Z[b, t, j]
                    Z[b, t + 1, i] = acc

    return lq_sweep, linear_recursion, riccati_sweep


def available() -> bool:
    """True when numba is importable (the kernels compile on their first call)."""
    return _kernels() is not None


def applies(*tensors: Tensor) -> bool:
    """Whether ``method="auto"`` takes the compiled path for these inputs: numba installed,
    every tensor on the CPU in float32/64 and not requiring grad.  (On a CPU the compiled
    recursion was faster than the scans at every size measured, n = 2 to 101: 7-27x.)"""
    return (available()
            and all(t.device.type == "cpu" and not t.requires_grad
                    and t.dtype in (torch.float32, torch.float64) for t in tensors))


def chosen(method: str, *tensors: Tensor) -> bool:
    """Whether a solver's ``method`` ("compiled", "auto" or a scan method) takes the compiled
    path; "compiled" where it cannot run is a ValueError naming what is missing."""
    if method != "compiled":
        return method == "auto" and applies(*tensors)
    if not available():
        raise ValueError('method="compiled" needs numba: pip install "torch-ilqr[fast]"')
    bad = [tuple(t.shape) for t in tensors if t.device.type != "cpu" or t.requires_grad
           or t.dtype not in (torch.float32, torch.float64)]
    if bad:
        raise ValueError('method="compiled" runs on CPU float32/float64 tensors that do not '
                         f"require grad; got inputs of shapes {bad} that do not qualify")
    return True


def _array(t: Tensor, dtype) -> np.ndarray:
    return np.ascontiguousarray(t.detach().numpy(), dtype=dtype)


def _per_step(R: Tensor) -> Tensor:
    """(m, m), (B, m, m) or (B, N, m, m) as a 4-dim (B or 1, N or 1, m, m) view."""
    return R if R.ndim == 4 else (R if R.ndim == 3 else R.unsqueeze(0)).unsqueeze(1)


def lq_solve(A, Bu, d, Q, R, Qf, q, r, qN, R_model=None):
    """The LQ problem by one compiled Riccati recursion per member.  Returns S (B, N+1, n, n),
    s (B, N+1, n), G = [k | K] (B, N, m, 1+n), dX (B, N+1, n), dU (B, N, m), ok (B,) bool:
    every Q_uu positive definite (else that member's outputs are 0, NaN if R was not finite)
    and everything finite, and the step model (B, 3) of ``parallel_lqr.step_model`` with
    ``R_model`` (default R) as the control weight."""
    Bn, N, n, m = Bu.shape
    dt = np.float64 if A.dtype == torch.float64 else np.float32
    Qm, Qfm = (M if M.ndim == 3 else M.unsqueeze(0) for M in (Q, Qf))
    arrays = [_array(t, dt) for t in (A, Bu, d, Qm, _per_step(R), Qfm, q, r, qN,
                                      _per_step(R if R_model is None else R_model))]
    S = np.empty((Bn, N + 1, n, n), dt)
    s = np.empty((Bn, N + 1, n), dt)
    G = np.empty((Bn, N, m, 1 + n), dt)
    dX = np.empty((Bn, N + 1, n), dt)
    dU = np.empty((Bn, N, m), dt)
    ok = np.empty(Bn, np.bool_)
    model = np.empty((Bn, 3), dt)
    _kernels()[0](*arrays, S, s, G, dX, dU, ok, model)
    return tuple(torch.from_numpy(a) for a in (S, s, G, dX, dU, ok, model))


def linear_recursion(M: Tensor, c: Tensor, z0: Tensor) -> Tensor:
    """Z (B, N+1, n) with Z_0 = z0, Z_{t+1} = M_t Z_t + c_t; M (B, N, n, n), c (B, N, n)."""
    Bn, N, n = c.shape
    dt = np.float64 if c.dtype == torch.float64 else np.float32
    Z = np.empty((Bn, N + 1, n), dt)
    _kernels()[1](_array(M, dt), _array(c, dt), _array(z0, dt), Z)
    return torch.from_numpy(Z)


# Jacobians A_k with at most this fraction of nonzeros (union over members and steps) and at
# least BLAS_MIN_N states go to ``riccati_backward`` in CSC form: its products then cost
# O(n · nnz) per step instead of O(n³)
SPARSE_JACOBIAN_MAX_DENSITY = 0.25


def column_pattern(A: Tensor) -> ColumnPattern | None:
    """The nonzeros of A (B, N, n, n), the union over members and steps and the diagonal, as a
    ``ColumnPattern``; None when n < BLAS_MIN_N or more than SPARSE_JACOBIAN_MAX_DENSITY of the
    entries are nonzero."""
    n = A.shape[-1]
    if n < BLAS_MIN_N:
        return None
    mask = A.ne(0).flatten(0, -3).any(0)  # (n, n)
    if int(mask.sum()) > SPARSE_JACOBIAN_MAX_DENSITY * n * n:
        return None
    return ColumnPattern(mask)


def riccati_backward(A, Bu, Q, R, Qf, q, r, qN, mu=None, pattern=None):
    """iLQR's backward pass (no defects) by one compiled Riccati recursion per member.

    A (B, N, n, n), or with a ``ColumnPattern`` ``pattern`` its values on it (B, N, nnz);
    Bu (B, N, n, m); Q, Q_f (n, n) or (B, n, n); R (m, m), (B, m, m) or (B, N, m, m);
    q (B, N, n), r (B, N, m), q_N (B, n) the cost's gradients; ``mu`` (B,) the relative
    Levenberg–Marquardt shift (None: 0).  Returns G = [k | K] (B, N, m, 1+n), d1 = Σ kᵀQ_u
    and d2 = Σ kᵀQ_uu k (B,), pd (B,) (every Q_uu + shift positive definite; else that
    member's G is 0, NaN where Q_uu was not finite) and finite
    (B,) (G, d1, d2 finite)."""
    Bn, N, n, m = Bu.shape
    dt = np.float64 if Bu.dtype == torch.float64 else np.float32
    Qm, Qfm = (M if M.ndim == 3 else M.unsqueeze(0) for M in (Q, Qf))
    arrays = [_array(t, dt) for t in (Bu, Qm, _per_step(R), Qfm, q, r, qN)]
    mu = np.zeros(Bn, dt) if mu is None else _array(mu.expand(Bn), dt)
    if pattern is None:
        sparse = (_array(A, dt), np.empty(0, np.int64), np.empty(0, np.int64),
                  np.zeros((1, 1, 1), dt))
    else:
        ptr, rows = (np.ascontiguousarray(t.numpy(), dtype=np.int64)
                     for t in (pattern.ptr, pattern.rows))
        sparse = (np.zeros((1, 1, 1, 1), dt), ptr, rows, _array(A, dt))
    G = np.empty((Bn, N, m, 1 + n), dt)
    d12 = np.empty((Bn, 2), dt)
    pd, finite = np.empty(Bn, np.bool_), np.empty(Bn, np.bool_)
    _kernels()[2](*sparse, *arrays, mu, G, d12, pd, finite)
    G, d12, pd, finite = (torch.from_numpy(a) for a in (G, d12, pd, finite))
    return G, d12[:, 0], d12[:, 1], pd, finite
