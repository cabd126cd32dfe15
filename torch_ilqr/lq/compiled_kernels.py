"""The numba kernels of ``lq.compiled``: the Riccati step of the LQ subproblem and of iLQR's
backward pass, the sweeps over members and steps, and a linear recursion, as plain functions on
NumPy arrays that ``build`` compiles (shapes and conventions: ``lq.compiled``, ``LQArrays``).

Every loop is written out (no NumPy calls but ``np.dot`` from n = BLAS_MIN_N on), so that the
compiled code is one pass over (member, step).  The order of the arithmetic decides the last
bits of the results (S symmetric bit for bit, the two sweeps' gains equal): keep it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from torch_ilqr._internal import numba as _numba

# from this state size on, the products S A, S B, Bᵀ(S A), Aᵀ(S A) and Q_uxᵀK call BLAS
# (np.dot) in the kernel; below it loops are faster (no call overhead)
BLAS_MIN_N = 12


# The kernels' arguments: a few named tuples of arrays (numba passes them as tuples, each field
# typed on its own), so that no call site lists twenty arrays in an order nobody can check.


class LQArrays(NamedTuple):
    """One batch of LQ problems as the kernels read them (B the members; a leading 1 is shared
    by every member, a second-axis 1 of R by every step):

    A (B|1, N, n, n) dense, or a (1, 1, 1, 1) placeholder when ``ptr`` is not empty: then A_t
    in CSC form, column j's entries Av[b, t, p] in rows rows[p], p in ptr[j]:ptr[j+1]
    (ptr (n+1,), rows (nnz,), Av (B, N, nnz); else ptr and rows empty, Av (1, 1, 1));
    Bu (B, N, n, m); d (B|1, N, n) the defects; Q, Qf (B|1, n, n); R (B|1, N|1, m, m);
    q (B, N, n), r (B, N, m), qN (B, n) the linear terms."""

    A: np.ndarray
    ptr: np.ndarray
    rows: np.ndarray
    Av: np.ndarray
    Bu: np.ndarray
    d: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    Qf: np.ndarray
    q: np.ndarray
    r: np.ndarray
    qN: np.ndarray


class LQSolution(NamedTuple):
    """What ``_lq_sweep`` writes: S (B, N+1, n, n), s (B, N+1, n), G = [k | K] (B, N, m, 1+n),
    dX (B, N+1, n), dU (B, N, m), ok (B,) bool, model (B, 3) (slope, curvature, costate)."""

    S: np.ndarray
    s: np.ndarray
    G: np.ndarray
    dX: np.ndarray
    dU: np.ndarray
    ok: np.ndarray
    model: np.ndarray


class BackwardPass(NamedTuple):
    """What ``_riccati_sweep`` writes: G = [k | K] (B, N, m, 1+n), d12 (B, 2) = (Σ kᵀQ_u,
    Σ kᵀQ_uu k), pd and finite (B,) bool, S0 (B, n, n) or (0, n, n): not wanted."""

    G: np.ndarray
    d12: np.ndarray
    pd: np.ndarray
    finite: np.ndarray
    S0: np.ndarray


class Workspace(NamedTuple):
    """One step's buffers: w (n,) = s + S d, SA (n, n), SB (n, m), P (n, n), H (m, 1+n) =
    [Q_u | Q_ux], Hx (m, n), K (m, n), L (m, m) Q_uu's Cholesky factor, Quu (m, m)."""

    w: np.ndarray
    SA: np.ndarray
    SB: np.ndarray
    P: np.ndarray
    H: np.ndarray
    Hx: np.ndarray
    K: np.ndarray
    L: np.ndarray
    Quu: np.ndarray
# The kernels and the helpers they call are module-level functions, compiled by ``_kernels``
# on first use, which rebinds each helper's name to its numba dispatcher: the kernels then
# call the compiled helpers as globals.  Not closure variables: numba keys its disk cache on
# the pickled closure cells, and a dispatcher pickles differently in every process, so a
# kernel with helper cells would recompile (~10 s) in each one.

def _member(X, b):  # pragma: no cover - compiled
    # the index of member b in an array whose leading axis is B or 1 (shared)
    return min(b, X.shape[0] - 1)


def _sparse_tmul(ptr, row, Av, X, out):  # pragma: no cover - compiled
    # out = Aᵀ X for A (n, n) in CSC form, X (n, p): row j of out from column j of A
    for j in range(ptr.shape[0] - 1):
        out[j] = 0.0
        for p in range(ptr[j], ptr[j + 1]):
            v, rp = Av[p], row[p]
            for i in range(X.shape[1]):
                out[j, i] += v * X[rp, i]


def _symmetric_sum(X, Y, out):  # pragma: no cover - compiled
    # out = ½ ((X + Xᵀ) + (Y + Yᵀ)), X, Y (n, n): symmetric bit for bit whatever X and Y
    # are (the two sums commute; a BLAS product Y = L Lᵀ may differ from Yᵀ in the last bit)
    for i in range(X.shape[0]):
        for j in range(i + 1):
            v = 0.5 * ((X[i, j] + X[j, i]) + (Y[i, j] + Y[j, i]))
            out[i, j] = v
            out[j, i] = v


def _value_products(ptr, rows, d, bd, t, s1, S1, At, Avt, Bt, w, SA, SB, P
                    ):  # pragma: no cover - compiled
    # w = s1 + S1 d_t, SA = S1 A, SB = S1 B: s1 = (s, iS, j1) selects s's row and bd, t d's
    # (at small n a view per row costs as much as the arithmetic); A in CSC form (ptr, rows,
    # Avt) when ptr is not empty
    n, m = Bt.shape
    blas = n >= BLAS_MIN_N  # the n³ and n²m products by BLAS (np.dot), else as loops
    sparse = ptr.shape[0] > 0
    if sparse:  # P = Aᵀ S (S symmetric), then SA = Pᵀ
        _sparse_tmul(ptr, rows, Avt, S1, P)
        SA[:] = P.T
    elif blas:
        np.dot(S1, At, SA)
    if blas:
        np.dot(S1, Bt, SB)
    # (the inner loops run along contiguous rows: they vectorize)
    s, iS, j1 = s1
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


def _control_terms(ptr, rows, rt, Avt, Bt, w, SA, SB, H, Hx):  # pragma: no cover - compiled
    # H = [Q_u | Q_ux] = [r_t + Bᵀw | BᵀSA]
    n, m = Bt.shape
    blas, sparse = n >= BLAS_MIN_N, ptr.shape[0] > 0
    loops = not blas and not sparse
    H[:, 0] = rt
    if sparse:  # Q_ux = (SB)ᵀ A over A's nonzeros
        for j in range(n):
            for a in range(m):
                acc = 0.0
                for k in range(ptr[j], ptr[j + 1]):
                    acc += Avt[k] * SB[rows[k], a]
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


def _factor_control_hessian(R, br, tr, Bt, shift, SB, L, Quu):  # pragma: no cover - compiled
    # Q_uu = R[br, tr] + BᵀSB into Quu and the Cholesky factor of Q_uu + shift · tr(Q_uu)/m · I
    # into L (lower triangle), row by row; False where that is not positive definite
    n, m = Bt.shape
    add = 0.0
    if shift != 0.0:  # shift · tr(Q_uu) / m
        for a in range(m):
            acc = R[br, tr, a, a]
            for i in range(n):
                acc += Bt[i, a] * SB[i, a]
            add += acc
        add *= shift / m
    for a in range(m):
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
                return False
    return True


def _solve_gains(H, L, Quu, Gt):  # pragma: no cover - compiled
    # G = −Q_uu⁻¹ [Q_u | Q_ux] (forward, back substitution with L); returns (kᵀQ_u, kᵀQ_uu k)
    m = Gt.shape[0]
    for j in range(Gt.shape[1]):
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
    return d1, d2


def _shifted_terms(Gt, s0, H, Hx, Quu):  # pragma: no cover - compiled
    # the shifted gains' value (Tassa, Erez & Todorov 2012, eq. 11): H ← Y = Q_uu G + 2H and
    # s0 += ½(KᵀY_u − Y_xᵀk)
    m, n = Gt.shape[0], Gt.shape[1] - 1
    H *= 2.0
    for a in range(m):
        for c in range(m):
            for j in range(1 + n):
                H[a, j] += Quu[a, c] * Gt[c, j]
    for a in range(m):
        for i in range(n):
            s0[i] += 0.5 * (Gt[a, 1 + i] * H[a, 0] - H[a, 1 + i] * Gt[a, 0])
    if n >= BLAS_MIN_N:
        Hx[:] = H[:, 1:]


def _value_update(ptr, rows, At, Avt, Gt, shift, s0, w, SA, P, H, Hx, K
                  ):  # pragma: no cover - compiled
    # P = AᵀSA + Q_uxᵀ K (before symmetrization) and s0 += Aᵀ(s + S d) + Q_uxᵀ k
    m, n = Gt.shape[0], Gt.shape[1] - 1
    blas, sparse = n >= BLAS_MIN_N, ptr.shape[0] > 0
    if sparse:
        _sparse_tmul(ptr, rows, Avt, SA, P)
        for j in range(n):
            acc = 0.0
            for k in range(ptr[j], ptr[j + 1]):
                acc += Avt[k] * w[rows[k]]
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


def _riccati_step(p, b, t, S, s, iS, j1, j0, shift, work, G):  # pragma: no cover - compiled
    # One step of member b from (S1, s1) = (S[iS, j1], s[iS, j1]) with the defect d_t: the
    # gains G[b, t] = [k | K] and S0 = S[iS, j0] = sym(Q + AᵀSA + Q_uxᵀK), s0 = q + Aᵀw +
    # Q_uxᵀk with w = s1 + S1 d (shift 0: the exact minimizer).  A relative
    # Levenberg–Marquardt shift > 0 factors Q_uu + shift · tr(Q_uu)/m · I and takes the value
    # of those gains (Tassa, Erez & Todorov 2012, eq. 11): Q_ux and Q_u replaced by
    # Y = Q_uu G + 2[Q_u | Q_ux] in the updates, and s0 gets ½(KᵀY_u − Y_xᵀk) more.  p is the
    # problem (LQArrays), work a Workspace.  Whole arrays and indices come in, and the step's
    # views are taken once, here: at small n a view costs as much as the arithmetic.
    # Returns (Q_uu + shift positive definite, kᵀQ_u, kᵀQ_uu k).
    A, ptr, rows, Av, Bu, d, Q, R, _, q, r, _ = p  # unpacked once: a field per use costs
    w, SA, SB, P, H, Hx, K, L, Quu = work  # a reference count, as much as small arithmetic
    S1, At, Bt, Gt = S[iS, j1], A[_member(A, b), t], Bu[b, t], G[b, t]
    Avt = Av[_member(Av, b), t] if ptr.shape[0] > 0 else Av[0, 0]
    _value_products(ptr, rows, d, _member(d, b), t, (s, iS, j1), S1, At, Avt, Bt, w, SA, SB, P)
    _control_terms(ptr, rows, r[b, t], Avt, Bt, w, SA, SB, H, Hx)
    if not _factor_control_hessian(R, _member(R, b), t if R.shape[1] > 1 else 0, Bt, shift, SB,
                                   L, Quu):
        return False, 0.0, 0.0
    d1, d2 = _solve_gains(H, L, Quu, Gt)
    s0 = s[iS, j0]
    s0[:] = q[b, t]
    if shift != 0.0:
        _shifted_terms(Gt, s0, H, Hx, Quu)
    _value_update(ptr, rows, At, Avt, Gt, shift, s0, w, SA, P, H, Hx, K)
    _symmetric_sum(P, Q[_member(Q, b)], S[iS, j0])
    return True, d1, d2


def _workspace(n, m, like):  # pragma: no cover - compiled
    dt = like.dtype
    return Workspace(np.empty(n, dt), np.empty((n, n), dt), np.empty((n, m), dt),
                     np.empty((n, n), dt), np.empty((m, 1 + n), dt), np.empty((m, n), dt),
                     np.empty((m, n), dt), np.empty((m, m), dt), np.empty((m, m), dt))


def _fill_value(work, R):  # pragma: no cover - compiled
    # what a member whose Q_uu was not positive definite gets: 0, NaN where Q_uu itself was
    # not finite
    return 0.0 if np.isfinite(work.SB).all() and np.isfinite(R).all() else np.nan


def _backward_sweep(p, b, out, work):  # pragma: no cover - compiled
    # the Riccati recursion of member b into out (LQSolution); False if a Q_uu was not
    # positive definite
    N = p.Bu.shape[1]
    bf = _member(p.Qf, b)
    S, s, G = out.S, out.s, out.G  # once, not per step (a field costs a reference count)
    s[b, N] = p.qN[b]
    S[b, N] = 0.5 * (p.Qf[bf] + p.Qf[bf].T)  # symmetric bit for bit
    for t in range(N - 1, -1, -1):
        good, _, _ = _riccati_step(p, b, t, S, s, b, t + 1, t, 0.0, work, G)
        if not good:
            return False
    return True


def _forward_sweep(p, b, Rm, out):  # pragma: no cover - compiled
    # the forward sweep of member b, and the step's model (``parallel_lqr.step_model``) with
    # the control weight Rm (B|1, N|1, m, m)
    Bn, N, n, m = p.Bu.shape
    S, s, G, dX, dU = out.S, out.s, out.G, out.dX, out.dU
    A, Bu, d, q, r = p.A, p.Bu, p.d, p.q, p.r
    Q, Qf = p.Q[_member(p.Q, b)], p.Qf[_member(p.Qf, b)]
    dX[b, 0] = 0.0
    slope, curvature, costate = 0.0, 0.0, 0.0
    brm, per_step_m = _member(Rm, b), Rm.shape[1] > 1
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
                curvature += xt[i] * Q[i, j] * xt[j]
        Sn, sn = S[b, t + 1], s[b, t + 1]
        for i in range(n):
            acc = sn[i]
            for j in range(n):
                acc += Sn[i, j] * xn[j]
            costate = max(costate, abs(acc))
    xN = dX[b, N]
    for i in range(n):
        slope += p.qN[b, i] * xN[i]
        for j in range(n):
            curvature += xN[i] * Qf[i, j] * xN[j]
    out.model[b, 0], out.model[b, 1], out.model[b, 2] = slope, curvature, costate


def _lq_sweep(p, Rm, out):  # pragma: no cover - compiled
    # the LQ problem p (LQArrays, A dense) into out (LQSolution); Rm the model's control weight
    Bn, N, n, m = p.Bu.shape
    work = _workspace(n, m, p.A)
    for b in range(Bn):
        if not _backward_sweep(p, b, out, work):
            # not positive definite: no step (NaN where Q_uu itself was not finite)
            fill = _fill_value(work, p.R[_member(p.R, b)])
            out.S[b] = fill
            out.s[b] = fill
            out.G[b] = fill
            out.dX[b] = fill
            out.dU[b] = fill
            out.model[b] = fill
            out.ok[b] = False
            continue
        _forward_sweep(p, b, Rm, out)
        out.ok[b] = np.isfinite(out.G[b]).all() and np.isfinite(out.dX[b]).all() and \
            np.isfinite(out.dU[b]).all()


def _riccati_sweep(p, mu, out):  # pragma: no cover - compiled
    # iLQR's backward pass of p (LQArrays without defects) with the shifts mu (B,) into out
    # (BackwardPass); S_t lives in Sb[0, t % 2]
    Bn, N, n, m = p.Bu.shape
    work = _workspace(n, m, p.Bu)
    Sb, sb = np.empty((1, 2, n, n), p.Bu.dtype), np.empty((1, 2, n), p.Bu.dtype)  # t+1, t
    for b in range(Bn):
        bf = _member(p.Qf, b)
        j1 = N % 2
        for i in range(n):
            sb[0, j1, i] = p.qN[b, i]
            for j in range(n):
                Sb[0, j1, i, j] = 0.5 * (p.Qf[bf, i, j] + p.Qf[bf, j, i])
        good, d1, d2 = True, 0.0, 0.0
        G = out.G
        for t in range(N - 1, -1, -1):
            good, e1, e2 = _riccati_step(p, b, t, Sb, sb, 0, (t + 1) % 2, t % 2, mu[b], work, G)
            if not good:
                break
            d1 += e1
            d2 += e2
        wanted = out.S0.shape[0] > 0
        if good:
            out.d12[b, 0], out.d12[b, 1] = d1, d2
            out.pd[b] = True
            if wanted:
                out.S0[b] = Sb[0, 0]
            out.finite[b] = np.isfinite(out.G[b]).all() and np.isfinite(d1 + d2)
        else:  # not positive definite: zero gains (NaN where Q_uu itself was not finite)
            fill = _fill_value(work, p.R[_member(p.R, b)])
            out.G[b] = fill
            out.d12[b] = fill
            if wanted:
                out.S0[b] = fill
            out.pd[b] = False
            out.finite[b] = fill == 0.0


def _linear_recursion(M, c, z0, Z):  # pragma: no cover - compiled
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


_HELPERS = ("_member", "_sparse_tmul", "_symmetric_sum", "_value_products",
            "_control_terms", "_factor_control_hessian", "_solve_gains", "_shifted_terms",
            "_value_update", "_riccati_step", "_fill_value", "_backward_sweep", "_forward_sweep")


class Kernels(NamedTuple):
    lq_sweep: object
    linear_recursion: object
    riccati_sweep: object


def build(jit) -> Kernels:
    """The compiled kernels (``Kernels``) by numba's ``jit``; the helpers' module names become
    their (inlined) numba dispatchers, so that the kernels call compiled code.  Once per
    process (``compiled._kernels`` caches it)."""
    names = globals()
    inline = _numba.inlined()
    for name in _HELPERS:
        names[name] = inline(names[name])
    names["_workspace"] = jit(_workspace)
    return Kernels(jit(_lq_sweep), jit(_linear_recursion), jit(_riccati_sweep))
