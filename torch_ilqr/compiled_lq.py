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

# from this state size on, the products S A, S B, Bᵀ(S A), Aᵀ(S A) and Q_uxᵀK call BLAS
# (np.dot) in the kernel; below it loops are faster (no call overhead)
BLAS_MIN_N = 12


@_numba.kernels
def _kernels(jit):

    @jit
    def lq_sweep(A, Bu, d, Q, R, Qf, q, r, qN, Rm, S, s, G, dX, dU, ok, model):  # pragma: no cover
        Bn, N, n, m = Bu.shape
        blas = n >= BLAS_MIN_N  # the n³ and n²m products by BLAS (np.dot), else as loops
        SA, P = np.empty((n, n), A.dtype), np.empty((n, n), A.dtype)
        SB, w = np.empty((n, m), A.dtype), np.empty(n, A.dtype)
        H = np.empty((m, 1 + n), A.dtype)  # [Q_u | Q_ux]
        Hx, K = np.empty((m, n), A.dtype), np.empty((m, n), A.dtype)  # contiguous, for BLAS
        L = np.empty((m, m), A.dtype)      # Cholesky factor of Q_uu
        for b in range(Bn):
            bq, bf, br = min(b, Q.shape[0] - 1), min(b, Qf.shape[0] - 1), min(b, R.shape[0] - 1)
            per_step = R.shape[1] > 1
            s[b, N] = qN[b]
            S[b, N] = Qf[bf]
            good = True
            for t in range(N - 1, -1, -1):
                St, At, Bt = S[b, t + 1], A[b, t], Bu[b, t]
                if blas:
                    np.dot(St, At, SA)
                    np.dot(St, Bt, SB)
                # (the inner loops run along contiguous rows: they vectorize)
                for i in range(n):
                    acc = s[b, t + 1, i]
                    for l in range(n):
                        acc += St[i, l] * d[b, t, l]
                    w[i] = acc  # s + S d
                    if blas:
                        continue
                    SA[i] = 0.0
                    SB[i] = 0.0
                    for l in range(n):
                        sil = St[i, l]
                        for j in range(n):
                            SA[i, j] += sil * At[l, j]
                        for c in range(m):
                            SB[i, c] += sil * Bt[l, c]
                H[:, 0] = r[b, t]  # [Q_u | Q_ux] = [r + Bᵀw | BᵀSA]
                if blas:
                    np.dot(Bt.T, SA, Hx)
                    H[:, 1:] = Hx
                else:
                    H[:, 1:] = 0.0
                for i in range(n):
                    wi = w[i]
                    for a in range(m):
                        bia = Bt[i, a]
                        H[a, 0] += bia * wi
                        if not blas:
                            for j in range(n):
                                H[a, 1 + j] += bia * SA[i, j]
                Rt = R[br, t if per_step else 0]
                for a in range(m):  # Q_uu = R + BᵀSB, factored row by row (lower triangle)
                    for c in range(a + 1):
                        acc = 0.5 * (Rt[a, c] + Rt[c, a])
                        for i in range(n):
                            acc += Bt[i, a] * SB[i, c]
                        for e in range(c):
                            acc -= L[a, e] * L[c, e]
                        if c < a:
                            L[a, c] = acc / L[c, c]
                        elif acc > 0.0:
                            L[a, a] = np.sqrt(acc)
                        else:
                            good = False
                            break
                    if not good:
                        break
                if not good:
                    break
                Gt = G[b, t]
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
                # S_t = sym(Q + AᵀSA + Q_uxᵀ K),  s_t = q + Aᵀ(s + S d) + Q_uxᵀ k
                st = s[b, t]
                st[:] = q[b, t]
                if blas:
                    np.dot(At.T, SA, P)
                else:
                    P[:] = 0.0
                for l in range(n):
                    wl = w[l]
                    for i in range(n):
                        ali = At[l, i]
                        st[i] += ali * wl
                        if not blas:
                            for j in range(n):
                                P[i, j] += ali * SA[l, j]
                if blas:
                    K[:] = Gt[:, 1:]
                    P += np.dot(Hx.T, K)
                for a in range(m):
                    for i in range(n):
                        hai = H[a, 1 + i]
                        st[i] += hai * Gt[a, 0]
                        if not blas:
                            for j in range(n):
                                P[i, j] += hai * Gt[a, 1 + j]
                Sn = S[b, t]
                for i in range(n):
                    for j in range(i + 1):
                        v = 0.5 * (P[i, j] + P[j, i] + Q[bq, i, j] + Q[bq, j, i])
                        Sn[i, j] = v
                        Sn[j, i] = v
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

    return lq_sweep, linear_recursion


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
