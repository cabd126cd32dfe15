"""Compiled (numba) sequential solves on a CPU: the LQ subproblem with defects by the Riccati
recursion (the time-parallel mode), iLQR's backward pass (the sequential mode, A_k dense or
in CSC form), and linear recursions z_{t+1} = M_t z_t + c_t.

On a CPU the scans' O(log N) depth buys nothing: every combine (an n × n inverse and ~10
products, 34 torch calls) costs its dispatch at small n, and the scan does several times the
recursion's flops at any n.  The O(N) recursion as one compiled loop over (member, step) does
the same solve 7-27x faster at n = 2 to 101 (``benchmarks/bench_latency.py --lq``), and
iLQR's backward pass 1.6-35x faster than the batched torch sweep (``--backward``); from
n = BLAS_MIN_N the dense n³ and n²m products per step call BLAS (SciPy's, through
``np.dot``: its threads follow OPENBLAS_NUM_THREADS / threadpoolctl), with sparse Jacobians
the A products run over A's nonzeros, O(n · nnz).  Both kernels share one step
(``_riccati_step``).  The LQ kernel's forward sweep also returns the step's model
(``parallel_lqr.step_model``).  ``parallel_lqr.solve_lq``, ``scan.affine_scan`` and
``lqr._backward`` use these kernels under ``method="auto"`` for CPU tensors that do not
require grad, when numba is installed (``pip install torch-ilqr[fast]``).

Problem and shapes as ``torch_ilqr.lq.parallel`` (half-cost convention):
  A (B, N, n, n), Bu (B, N, n, m), d, q (B, N, n), r (B, N, m), q_N (B, n);
  Q, Q_f (n, n) or (B, n, n); R (m, m), (B, m, m) or (B, N, m, m).
The loops are single-threaded; compiled on first use per dtype (~10 s for the first kernel,
~7 s for the next), cached on disk where numba can write (then ~0.3 s to load).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from torch_ilqr._internal import numba as _numba
from torch_ilqr._internal.sparse import SPARSE_JACOBIAN_MAX_DENSITY, ColumnPattern

# from this state size on, the products S A, S B, Bᵀ(S A), Aᵀ(S A) and Q_uxᵀK call BLAS
# (np.dot) in the kernel; below it loops are faster (no call overhead)
BLAS_MIN_N = 12


@_numba.kernels
def _kernels(jit):
    # The helpers the kernels call are module globals, not closure variables: numba keys its
    # disk cache on the pickled closure cells, and a dispatcher pickles differently in every
    # process, so a kernel with helper cells would recompile (~10 s) in each one.
    global _sparse_tmul, _symmetric_sum, _riccati_step, _workspace

    @_numba.inlined()
    def _sparse_tmul(ptr, row, Av, X, out):  # pragma: no cover - compiled
        # out = Aᵀ X for A (n, n) in CSC form, X (n, p): row j of out from column j of A
        for j in range(ptr.shape[0] - 1):
            out[j] = 0.0
            for p in range(ptr[j], ptr[j + 1]):
                v, rp = Av[p], row[p]
                for i in range(X.shape[1]):
                    out[j, i] += v * X[rp, i]

    @_numba.inlined()
    def _symmetric_sum(X, Y, out):  # pragma: no cover - compiled
        # out = ½ ((X + Xᵀ) + (Y + Yᵀ)), X, Y (n, n): symmetric bit for bit whatever X and Y
        # are (the two sums commute; a BLAS product Y = L Lᵀ may differ from Yᵀ in the last bit)
        for i in range(X.shape[0]):
            for j in range(i + 1):
                v = 0.5 * ((X[i, j] + X[j, i]) + (Y[i, j] + Y[j, i]))
                out[i, j] = v
                out[j, i] = v

    @_numba.inlined()
    def _riccati_step(S, s, iS, j1, j0, d, bd, A, ba, ptr, row, Av, bv, Bu, b, t, Q, bq, R, br, tr,
                     q, r, shift, work, G):  # pragma: no cover - compiled
        # One step from (S1, s1) = (S[iS, j1], s[iS, j1]) with the defect d[bd, t]: the
        # gains G[b, t] = [k | K] and S0 = S[iS, j0] = sym(Q + AᵀSA + Q_uxᵀK), s0 = q + Aᵀw +
        # Q_uxᵀk with w = s1 + S1 d (shift 0: the exact minimizer).  A relative
        # Levenberg–Marquardt shift > 0 factors Q_uu + shift · tr(Q_uu)/m · I and takes the
        # value of those gains (Tassa, Erez & Todorov 2012, eq. 11): Q_ux and Q_u replaced by
        # Y = Q_uu G + 2[Q_u | Q_ux] in the updates, and s0 gets ½(KᵀY_u − Y_xᵀk) more.  A
        # dense (A[ba, t]), or in CSC form when ptr is not empty: column j's entries
        # Av[bv, t, p] in rows row[p], p in ptr[j]:ptr[j+1].  Whole arrays and indices, not
        # views, come in: at small n a view per argument costs as much as the arithmetic.
        # Returns (Q_uu + shift positive definite, kᵀQ_u, kᵀQ_uu k).
        # (CPython passes more than 30 arguments as a tuple, which numba cannot inline: the
        # buffers come as one tuple, ``_workspace``)
        w, SA, SB, P, H, Hx, K, L, Quu = work
        S1, At, Bt, Gt = S[iS, j1], A[ba, t], Bu[b, t], G[b, t]
        n, m = Bt.shape
        blas = n >= BLAS_MIN_N  # the n³ and n²m products by BLAS (np.dot), else as loops
        sparse = ptr.shape[0] > 0
        Avt = Av[bv, t] if sparse else Av[0, 0]
        if sparse:  # P = Aᵀ S (S symmetric), then SA = Pᵀ
            _sparse_tmul(ptr, row, Avt, S1, P)
            SA[:] = P.T
        elif blas:
            np.dot(S1, At, SA)
        if blas:
            np.dot(S1, Bt, SB)
        # (the inner loops run along contiguous rows: they vectorize)
        for i in range(n):
            acc = s[iS, j1, i]
            for l in range(n):
                acc += S1[i, l] * d[bd, t, l]
            w[i] = acc  # s + S d
            if blas:
                continue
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
        loops = not blas and not sparse
        H[:, 0] = r[b, t]  # [Q_u | Q_ux] = [r + Bᵀw | BᵀSA]
        if sparse:  # Q_ux = (SB)ᵀ A over A's nonzeros
            for j in range(n):
                for a in range(m):
                    acc = 0.0
                    for p in range(ptr[j], ptr[j + 1]):
                        acc += Avt[p] * SB[row[p], a]
                    H[a, 1 + j] = acc
        elif blas:
            np.dot(Bt.T, SA, Hx)
            H[:, 1:] = Hx
        else:
            H[:, 1:] = 0.0
        for i in range(n):
            wi = w[i]
            for a in range(m):
                bia = Bt[i, a]
                H[a, 0] += bia * wi
                if loops:
                    for j in range(n):
                        H[a, 1 + j] += bia * SA[i, j]
        add = 0.0
        if shift != 0.0:  # shift · tr(Q_uu) / m
            for a in range(m):
                acc = R[br, tr, a, a]
                for i in range(n):
                    acc += Bt[i, a] * SB[i, a]
                add += acc
            add *= shift / m
        for a in range(m):  # Q_uu = R + BᵀSB, factored row by row (lower triangle)
            for c in range(a + 1):
                acc = 0.5 * (R[br, tr, a, c] + R[br, tr, c, a])
                for i in range(n):
                    acc += Bt[i, a] * SB[i, c]
                Quu[a, c] = acc
                Quu[c, a] = acc
                if c == a:
                    acc += add
                for e in range(c):
                    acc -= L[a, e] * L[c, e]
                if c < a:
                    L[a, c] = acc / L[c, c]
                elif acc > 0.0:
                    L[a, a] = np.sqrt(acc)
                else:
                    return False, 0.0, 0.0
        for j in range(1 + n):  # G = −Q_uu⁻¹ [Q_u | Q_ux]: forward, back substitution
            for a in range(m):
                acc = H[a, j]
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
            d1 += Gt[a, 0] * H[a, 0]
            for c in range(m):
                d2 += Gt[a, 0] * Quu[a, c] * Gt[c, 0]
        s0 = s[iS, j0]
        s0[:] = q[b, t]
        if shift != 0.0:  # H ← Y = Q_uu G + 2H; s0 += ½(KᵀY_u − Y_xᵀk)
            H *= 2.0
            for a in range(m):
                for c in range(m):
                    for j in range(1 + n):
                        H[a, j] += Quu[a, c] * Gt[c, j]
            for a in range(m):
                for i in range(n):
                    s0[i] += 0.5 * (Gt[a, 1 + i] * H[a, 0] - H[a, 1 + i] * Gt[a, 0])
            if blas:
                Hx[:] = H[:, 1:]
        # S_t = sym(Q + AᵀSA + Q_uxᵀ K),  s_t = q + Aᵀ(s + S d) + Q_uxᵀ k
        if sparse:
            _sparse_tmul(ptr, row, Avt, SA, P)
            for j in range(n):
                acc = 0.0
                for p in range(ptr[j], ptr[j + 1]):
                    acc += Avt[p] * w[row[p]]
                s0[j] += acc
        else:
            if blas:
                np.dot(At.T, SA, P)
            else:
                P[:] = 0.0
            for l in range(n):
                wl = w[l]
                for i in range(n):
                    ali = At[l, i]
                    s0[i] += ali * wl
                    if not blas:
                        for j in range(n):
                            P[i, j] += ali * SA[l, j]
        if blas:
            if sparse and shift == 0.0:
                Hx[:] = H[:, 1:]
            K[:] = Gt[:, 1:]
            P += np.dot(Hx.T, K)
        for a in range(m):
            for i in range(n):
                hai = H[a, 1 + i]
                s0[i] += hai * Gt[a, 0]
                if not blas:
                    for j in range(n):
                        P[i, j] += hai * Gt[a, 1 + j]
        _symmetric_sum(P, Q[bq], S[iS, j0])
        return True, d1, d2

    @jit
    def _workspace(n, m, like):  # pragma: no cover - compiled
        # w, SA, SB, P, H, Hx, K, L, Quu of ``_riccati_step``
        dt = like.dtype
        return (np.empty(n, dt), np.empty((n, n), dt), np.empty((n, m), dt),
                np.empty((n, n), dt), np.empty((m, 1 + n), dt), np.empty((m, n), dt),
                np.empty((m, n), dt), np.empty((m, m), dt), np.empty((m, m), dt))

    @jit
    def lq_sweep(A, Bu, d, Q, R, Qf, q, r, qN, Rm, S, s, G, dX, dU, ok, model):  # pragma: no cover
        Bn, N, n, m = Bu.shape
        work = _workspace(n, m, A)
        dense, no_values = np.empty(0, np.int64), np.empty((1, 1, 0), A.dtype)
        for b in range(Bn):
            bq, bf, br = min(b, Q.shape[0] - 1), min(b, Qf.shape[0] - 1), min(b, R.shape[0] - 1)
            per_step = R.shape[1] > 1
            s[b, N] = qN[b]
            S[b, N] = 0.5 * (Qf[bf] + Qf[bf].T)  # symmetric bit for bit
            good = True
            for t in range(N - 1, -1, -1):
                tr = t if per_step else 0
                good, _, _ = _riccati_step(S, s, b, t + 1, t, d, b, A, b, dense, dense,
                                          no_values, 0, Bu, b, t, Q, bq, R, br, tr, q, r, 0.0,
                                          work, G)
                if not good:
                    break
            if not good:  # not positive definite: no step (NaN where Q_uu itself was not finite)
                fill = 0.0 if np.isfinite(work[2]).all() and np.isfinite(R[br]).all() else np.nan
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
    def riccati_sweep(A, ptr, row, Av, Bu, Q, R, Qf, q, r, qN, mu, G, d12, pd, finite, S0
                      ):  # pragma: no cover - compiled
        # S0 (B, n, n) receives S_0 of each member, or has no rows: not wanted
        Bn, N, n, m = Bu.shape
        sparse = ptr.shape[0] > 0
        work = _workspace(n, m, Bu)
        Sb, sb = np.empty((1, 2, n, n), Bu.dtype), np.empty((1, 2, n), Bu.dtype)  # t+1, t
        no_defect = np.zeros((1, N, n), Bu.dtype)
        for b in range(Bn):
            bq, bf, br = min(b, Q.shape[0] - 1), min(b, Qf.shape[0] - 1), min(b, R.shape[0] - 1)
            per_step = R.shape[1] > 1
            j1 = N % 2  # S_t lives in Sb[0, t % 2]
            for i in range(n):
                sb[0, j1, i] = qN[b, i]
                for j in range(n):
                    Sb[0, j1, i, j] = 0.5 * (Qf[bf, i, j] + Qf[bf, j, i])
            good, d1, d2 = True, 0.0, 0.0
            ba, bv = (0, b) if sparse else (b, 0)
            for t in range(N - 1, -1, -1):
                j1, j0, tr = (t + 1) % 2, t % 2, t if per_step else 0
                good, e1, e2 = _riccati_step(Sb, sb, 0, j1, j0, no_defect, 0, A, ba, ptr, row,
                                            Av, bv, Bu, b, t, Q, bq, R, br, tr, q, r, mu[b],
                                            work, G)
                if not good:
                    break
                d1 += e1
                d2 += e2
            if good:
                d12[b, 0], d12[b, 1] = d1, d2
                pd[b] = True
                if S0.shape[0] > 0:
                    S0[b] = Sb[0, 0]
                finite[b] = np.isfinite(G[b]).all() and np.isfinite(d1 + d2)
            else:  # not positive definite: zero gains (NaN where Q_uu itself was not finite)
                fill = 0.0 if np.isfinite(work[2]).all() and np.isfinite(R[br]).all() else np.nan
                G[b] = fill
                d12[b] = fill
                if S0.shape[0] > 0:
                    S0[b] = fill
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


# Dense Jacobians A_k with at most this fraction of nonzeros (union over members and steps)
# and at least SPARSE_MIN_N states go to ``riccati_backward`` in CSC form: its products then
# cost O(n · nnz) per step instead of O(n³).  (A periodic tridiagonal A, N = 500: equal times
# at n = 16-32, 2x faster at n = 64, 2.8x at n = 101; below 32 finding the pattern in A's
# values costs more than it saves.)  Models that know their pattern hand it over at any n.
SPARSE_MIN_N = 32


def column_pattern(A: Tensor) -> ColumnPattern | None:
    """The nonzeros of A (B, N, n, n), the union over members and steps and the diagonal, as a
    ``ColumnPattern``; None when n < SPARSE_MIN_N or more than SPARSE_JACOBIAN_MAX_DENSITY of
    the entries are nonzero."""
    n = A.shape[-1]
    limit = SPARSE_JACOBIAN_MAX_DENSITY * n * n
    # the union has at least the first step's nonzeros: an O(n²) test rejects dense Jacobians
    # before the pass over all of A (20 ms at n = 101, N = 500)
    if n < SPARSE_MIN_N or A.numel() == 0 or int(A[(0,) * (A.ndim - 2)].count_nonzero()) > limit:
        return None
    mask = A.ne(0).flatten(0, -3).any(0)  # (n, n)
    return None if int(mask.sum()) > limit else ColumnPattern(mask)


def riccati_backward(A, Bu, Q, R, Qf, q, r, qN, mu=None, pattern=None, with_value=False):
    """iLQR's backward pass (no defects) by one compiled Riccati recursion per member.

    A (B, N, n, n), or with a ``ColumnPattern`` ``pattern`` its values on it (B, N, nnz);
    Bu (B, N, n, m); Q, Q_f (n, n) or (B, n, n); R (m, m), (B, m, m) or (B, N, m, m);
    q (B, N, n), r (B, N, m), q_N (B, n) the cost's gradients; ``mu`` (B,) the relative
    Levenberg–Marquardt shift (None: 0).  Returns G = [k | K] (B, N, m, 1+n), d1 = Σ kᵀQ_u
    and d2 = Σ kᵀQ_uu k (B,), pd (B,) (every Q_uu + shift positive definite; else that
    member's G is 0, NaN where Q_uu was not finite) and finite
    (B,) (G, d1, d2 finite); ``with_value``: also S_0 (B, n, n), the value Hessian at step 0
    (symmetric bit for bit; 0 or NaN as G where a Q_uu was not positive definite)."""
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
    S0 = np.empty((Bn if with_value else 0, n, n), dt)
    _kernels()[2](*sparse, *arrays, mu, G, d12, pd, finite, S0)
    G, d12, pd, finite = (torch.from_numpy(a) for a in (G, d12, pd, finite))
    out = (G, d12[:, 0], d12[:, 1], pd, finite)
    return (*out, torch.from_numpy(S0)) if with_value else out
