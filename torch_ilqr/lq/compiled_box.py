"""Compiled (numba) box-DDP backward pass on a CPU: the bounded Riccati sweep of
``riccati._boxed_step`` as one loop over (member, step), with the box QP of each step solved
in the loop (m = 1: the closed form clamp(−Q_u/Q_uu); m > 1: the projected Newton of
``box_qp.box_qp``, same rules and constants).

The batched torch sweep pays ~20 torch calls per step whatever the batch; at small n and m
(the pendulum: n = 2, m = 1, B = 1024, N = 100) they are most of a bounded solve's time.
Same gains as the torch sweep to rounding.  Problem and shapes (half-cost convention):
  A (B, N, n, n), Bu (B, N, n, m), Q, Q_f (n, n) or (B, n, n), R (m, m), (B, m, m) or
  (B, N, m, m), q (B, N, n), r (B, N, m), q_N (B, n), lower, upper (B, N, m) the bounds on δu.
"""

from __future__ import annotations

import numpy as np
import torch

from torch_ilqr._internal import numba as _numba
from torch_ilqr.lq.box_qp import BOX_QP_ARMIJO, BOX_QP_MAX_BACKTRACKS, BOX_QP_MAX_ITER, BOX_QP_TOL


@_numba.kernels
def _qp_helpers(jit):
    # helpers as module globals (numba's disk cache keys on closure cells; see lq/compiled.py)
    global _free_solve, _box_qp_step, _objective

    @_numba.inlined()
    def _free_solve(H, free, rhs, out, L):  # pragma: no cover - compiled
        # out_f = H_ff⁻¹ rhs_f, out_c = 0 (Cholesky of the free block); False if H_ff is not PD
        m = H.shape[0]
        for a in range(m):
            out[a] = 0.0
            for c in range(a + 1):
                if not (free[a] and free[c]):
                    continue
                acc = H[a, c]
                for e in range(c):
                    if free[e]:
                        acc -= L[a, e] * L[c, e]
                if c < a:
                    L[a, c] = acc / L[c, c]
                elif acc > 0.0:
                    L[a, a] = np.sqrt(acc)
                else:
                    return False
        for a in range(m):  # forward substitution
            if free[a]:
                acc = rhs[a]
                for e in range(a):
                    if free[e]:
                        acc -= L[a, e] * out[e]
                out[a] = acc / L[a, a]
        for a in range(m - 1, -1, -1):  # back substitution
            if free[a]:
                acc = out[a]
                for e in range(a + 1, m):
                    if free[e]:
                        acc -= L[e, a] * out[e]
                out[a] = acc / L[a, a]
        return True

    @_numba.inlined()
    def _objective(H, g, x):  # pragma: no cover - compiled
        f = 0.0
        for a in range(x.shape[0]):
            hx = 0.0
            for c in range(x.shape[0]):
                hx += H[a, c] * x[c]
            f += x[a] * (0.5 * hx + g[a])
        return f

    @_numba.inlined()
    def _box_qp_step(H, g, lo, hi, x, free, work, max_iter, tol, armijo, max_backtracks
                     ):  # pragma: no cover - compiled
        # box_qp.box_qp for one problem from x0 = 0: x, free filled; returns ok (H_ff PD)
        grad, d, trial, L = work
        m = x.shape[0]
        for a in range(m):
            x[a] = min(max(0.0, lo[a]), hi[a])
        ok = True
        for _ in range(max_iter):
            worst = 0.0
            for a in range(m):
                acc, scale = g[a], abs(g[a])
                for c in range(m):
                    acc += H[a, c] * x[c]
                    scale += abs(H[a, c]) * abs(x[c])
                grad[a] = acc
                free[a] = not ((x[a] <= lo[a] and acc > 0.0) or (x[a] >= hi[a] and acc < 0.0))
                if free[a]:
                    worst = max(worst, abs(acc) / (scale + 1e-300))
            if worst <= tol:
                break
            for a in range(m):
                trial[a] = -grad[a]
            pd = True
            for _ in range(m):  # entries on a bound that the Newton step leaves: clamp, re-solve
                pd = _free_solve(H, free, trial, d, L)
                out = False
                for a in range(m):
                    if free[a] and ((x[a] <= lo[a] and d[a] < 0.0)
                                    or (x[a] >= hi[a] and d[a] > 0.0)):
                        free[a] = False
                        out = True
                if not out:
                    break
            if not pd:
                ok = False
                break
            f0 = _objective(H, g, x)
            step, accepted = 1.0, False
            for _ in range(max_backtracks):
                slope = 0.0
                for a in range(m):
                    trial[a] = min(max(x[a] + step * d[a], lo[a]), hi[a])
                    slope += grad[a] * (trial[a] - x[a])
                if _objective(H, g, trial) - f0 <= armijo * slope:
                    accepted = True
                    break
                step *= 0.5
            if not accepted:  # no decrease along the projected arc: stationary to rounding
                break
            x[:] = trial
        for a in range(m):
            acc = g[a]
            for c in range(m):
                acc += H[a, c] * x[c]
            free[a] = not ((x[a] <= lo[a] and acc > 0.0) or (x[a] >= hi[a] and acc < 0.0))
        return ok

    return True


@_numba.kernels
def _sweep_helpers(jit):
    global _q_terms, _value_update

    @_numba.inlined()
    def _q_terms(S, s, At, Bt, Rt, rt, SA, SB, H, Quu):  # pragma: no cover - compiled
        # SA, SB, H = [Q_u | Q_ux] and Q_uu (symmetric) of one step, from S, s of the next
        n, m = Bt.shape
        for i in range(n):  # SA = S A, SB = S B
            for j in range(n):
                acc = 0.0
                for e in range(n):
                    acc += S[i, e] * At[e, j]
                SA[i, j] = acc
            for c in range(m):
                acc = 0.0
                for e in range(n):
                    acc += S[i, e] * Bt[e, c]
                SB[i, c] = acc
        for a in range(m):  # H = [Q_u | Q_ux], Q_uu = R + BᵀSB (symmetric)
            acc = rt[a]
            for i in range(n):
                acc += Bt[i, a] * s[i]
            H[a, 0] = acc
            for j in range(n):
                acc = 0.0
                for i in range(n):
                    acc += Bt[i, a] * SA[i, j]
                H[a, 1 + j] = acc
            for c in range(a + 1):
                acc = 0.5 * (Rt[a, c] + Rt[c, a])
                for i in range(n):
                    acc += Bt[i, a] * SB[i, c]
                Quu[a, c] = acc
                Quu[c, a] = acc

    @_numba.inlined()
    def _value_update(At, Gt, H, Quu, Y, qt, Qt, SA, s, S, s1, S1
                      ):  # pragma: no cover - compiled
        # returns the step's (Q_uᵀk, kᵀQ_uu k); s, S overwritten by this step's value
        n, m = At.shape[0], Gt.shape[0]
        d1, d2 = 0.0, 0.0
        # the value of this policy: Y = Q_uu G + 2H, s ← q + Aᵀs + ½(KᵀY_u + Y_xᵀk),
        # S ← sym(Q + AᵀSA + KᵀY_x)
        for a in range(m):
            d1 += Gt[a, 0] * H[a, 0]
            for j in range(1 + n):
                acc = 2.0 * H[a, j]
                for c in range(m):
                    acc += Quu[a, c] * Gt[c, j]
                Y[a, j] = acc
            for c in range(m):
                d2 += Gt[a, 0] * Quu[a, c] * Gt[c, 0]
        for i in range(n):
            acc = qt[i]
            for e in range(n):
                acc += At[e, i] * s[e]
            for a in range(m):
                acc += 0.5 * (Gt[a, 1 + i] * Y[a, 0] + Y[a, 1 + i] * Gt[a, 0])
            s1[i] = acc
            for j in range(n):
                acc = Qt[i, j]
                for e in range(n):
                    acc += At[e, i] * SA[e, j]
                for a in range(m):
                    acc += Gt[a, 1 + i] * Y[a, 1 + j]
                S1[i, j] = acc
        for i in range(n):
            s[i] = s1[i]
            for j in range(i + 1):
                v = 0.5 * (S1[i, j] + S1[j, i])
                S[i, j] = v
                S[j, i] = v
        return d1, d2

    return True


@_numba.kernels
def _kernels(jit):
    _qp_helpers()
    _sweep_helpers()

    @jit
    def box_sweep(A, Bu, Q, R, Qf, q, r, qN, lower, upper, mu, qp_options, G, d12, pd, finite
                  ):  # pragma: no cover - compiled
        Bn, N, n, m = Bu.shape
        max_iter, max_backtracks = int(qp_options[0]), int(qp_options[1])
        tol, armijo = qp_options[2], qp_options[3]
        dt = Bu.dtype
        S, s = np.empty((n, n), dt), np.empty(n, dt)
        S1, s1 = np.empty((n, n), dt), np.empty(n, dt)
        SA, SB, H = np.empty((n, n), dt), np.empty((n, m), dt), np.empty((m, 1 + n), dt)
        Quu, Hreg, Y = np.empty((m, m), dt), np.empty((m, m), dt), np.empty((m, 1 + n), dt)
        x, free, col = np.empty(m, dt), np.empty(m, np.bool_), np.empty(m, dt)
        work = (np.empty(m, dt), np.empty(m, dt), np.empty(m, dt), np.empty((m, m), dt))
        for b in range(Bn):
            bq, bf, br = min(b, Q.shape[0] - 1), min(b, Qf.shape[0] - 1), min(b, R.shape[0] - 1)
            for i in range(n):
                s[i] = qN[b, i]
                for j in range(n):
                    S[i, j] = 0.5 * (Qf[bf, i, j] + Qf[bf, j, i])
            good, d1, d2 = True, 0.0, 0.0
            for t in range(N - 1, -1, -1):
                At, Bt, Gt = A[b, t], Bu[b, t], G[b, t]
                Rt = R[br, t if R.shape[1] > 1 else 0]
                _q_terms(S, s, At, Bt, Rt, r[b, t], SA, SB, H, Quu)
                shift = 0.0
                if mu[b] != 0.0:  # relative Levenberg–Marquardt: mu · tr(Q_uu) / m
                    for a in range(m):
                        shift += Quu[a, a]
                    shift *= mu[b] / m
                for a in range(m):
                    for c in range(m):
                        Hreg[a, c] = Quu[a, c]
                    Hreg[a, a] += shift
                lo, hi = lower[b, t], upper[b, t]
                if m == 1:  # the closed form
                    h, g = Hreg[0, 0], H[0, 0]
                    k = min(max(-g / h, lo[0]), hi[0])
                    x[0] = k
                    slope = g + h * k
                    free[0] = not ((k <= lo[0] and slope > 0.0) or (k >= hi[0] and slope < 0.0))
                    ok = h > 0.0
                    for j in range(n):
                        Gt[0, 1 + j] = -H[0, 1 + j] / h if free[0] else 0.0
                else:
                    ok = _box_qp_step(Hreg, H[:, 0], lo, hi, x, free, work, max_iter, tol,
                                      armijo, max_backtracks)
                    for j in range(n):  # K_f = −Q_uu,ff⁻¹ Q_ux,f, zero rows where clamped
                        for a in range(m):
                            col[a] = H[a, 1 + j]
                        ok = _free_solve(Hreg, free, col, work[1], work[3]) and ok
                        for a in range(m):
                            Gt[a, 1 + j] = -work[1][a]
                if not ok:
                    good = False
                    break
                for a in range(m):
                    Gt[a, 0] = x[a]
                e1, e2 = _value_update(At, Gt, H, Quu, Y, q[b, t], Q[bq], SA, s, S, s1, S1)
                d1 += e1
                d2 += e2
            if good:
                d12[b, 0], d12[b, 1] = d1, d2
                pd[b] = True
                finite[b] = np.isfinite(G[b]).all() and np.isfinite(d1 + d2)
            else:  # not positive definite: zero gains (NaN where Q_uu itself was not finite)
                fill = 0.0 if np.isfinite(Quu).all() else np.nan
                G[b] = fill
                d12[b] = fill
                pd[b] = False
                finite[b] = fill == 0.0

    return box_sweep


def box_backward(A, Bu, Q, R, Qf, q, r, qN, lower, upper, mu=None):
    """The bounded backward pass, one compiled recursion per member.  Shapes as the module
    docstring; ``mu`` (B,) the relative Levenberg–Marquardt shift (None: 0).  Returns G =
    [k | K] (B, N, m, 1+n), d1 = Σ kᵀQ_u, d2 = Σ kᵀQ_uu k (B,), pd (B,) (every box QP's
    free block positive definite; else that member's G is 0, NaN where Q_uu was not finite)
    and finite (B,)."""
    Bn, N, n, m = Bu.shape
    dt = np.float64 if Bu.dtype == torch.float64 else np.float32
    Qm, Qfm = (M if M.ndim == 3 else M.unsqueeze(0) for M in (Q, Qf))
    Rm = R if R.ndim == 4 else (R if R.ndim == 3 else R.unsqueeze(0)).unsqueeze(1)
    arrays = [np.ascontiguousarray(t.detach().numpy(), dtype=dt)
              for t in (A, Bu, Qm, Rm, Qfm, q, r, qN, lower, upper)]
    mu = np.zeros(Bn, dt) if mu is None else np.ascontiguousarray(mu.expand(Bn).numpy(), dt)
    options = np.array([BOX_QP_MAX_ITER, BOX_QP_MAX_BACKTRACKS, BOX_QP_TOL, BOX_QP_ARMIJO], dt)
    G = np.empty((Bn, N, m, 1 + n), dt)
    d12 = np.empty((Bn, 2), dt)
    pd, finite = np.empty(Bn, np.bool_), np.empty(Bn, np.bool_)
    _kernels()(*arrays, mu, options, G, d12, pd, finite)
    G, d12, pd, finite = (torch.from_numpy(a) for a in (G, d12, pd, finite))
    return G, d12[:, 0], d12[:, 1], pd, finite
