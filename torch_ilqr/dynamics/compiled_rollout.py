"""Compiled (numba) backward-Euler rollouts of dense quadratic models ẋ = A x + G (x ⊗ x) + B u
(``QuadraticSystem`` with a ``DenseQuadraticTerm``, and ``StackedQuadraticSystem``: the ROMs of
``problems.reduce``), one loop over (member, step) instead of ~30 torch calls per Newton
iteration: open loop (``rollout``, used by ``DiscretizedSystem.rollout``) and under iLQR's
policy u_t = U_t + α k_t + K_t (x_t − X_t) (``closed_loop``, used by the solver's forward
pass).  Where ``applies``: numba installed, CPU, float32/64, nothing requiring grad (a
differentiable rollout stays on autograd), n <= MAX_STATES.

Each step solves r(y) = y − x − dt f(y, u) = 0 by the Newton iteration of
``DiscretizedSystem._newton`` with its start y = x + dt f(x, u) and its tolerance
(``newton_tolerance``: newton_tol (1 + max|x|), raised to the rounding floor
eps (3 + ‖dt f_y‖∞) (1 + max|x|)), the Newton matrix I − dt f_y(y) factored by Gaussian
elimination with partial pivoting.  Where a Newton step does not reduce max|r| (the torch
path then switches that member to Levenberg–Marquardt steps) or a step ends above 10 tol,
the kernel hands that member back (``ok`` False) and it runs through torch, so every result is
the torch path's up to rounding within the Newton tolerance.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from torch_ilqr._internal import numba as _numba
from torch_ilqr._internal.newton import RESIDUAL_TERMS

# beyond this the dense n³ Jacobian assembly per Newton iteration is the torch path's job
# (BLAS); the compiled loop is for the small models whose rollouts are dispatch-bound
MAX_STATES = 64


@_numba.kernels
def _helpers(jit):
    # module globals, so that numba's disk cache holds (see lq/compiled.py)
    global _field, _newton_matrix, _lu_solve, _newton_solve

    @_numba.inlined()
    def _field(A, G2, Bu, y, yy, out):  # pragma: no cover - compiled
        # out = A y + G (y ⊗ y) + B u, with G2 = G as (n, n²) and Bu = B u given
        n = y.shape[0]
        for j in range(n):
            for k in range(n):
                yy[j * n + k] = y[j] * y[k]
        for i in range(n):
            acc = Bu[i]
            for j in range(n):
                acc += A[i, j] * y[j]
            for c in range(n * n):
                acc += G2[i, c] * yy[c]
            out[i] = acc

    @_numba.inlined()
    def _newton_matrix(A, Gs, dt, y, J):  # pragma: no cover - compiled
        # J = I − dt (A + Σ_k Gs[:, :, k] y_k), Gs = G3 + G3ᵀ in (j, k); returns ‖dt f_y‖∞
        n = y.shape[0]
        bound = 0.0
        for i in range(n):
            row = 0.0
            for j in range(n):
                acc = A[i, j]
                for k in range(n):
                    acc += Gs[i, j, k] * y[k]
                v = dt * acc
                row += abs(v)
                J[i, j] = (1.0 if i == j else 0.0) - v
            bound = max(bound, row)
        return bound

    @_numba.inlined()
    def _lu_solve(J, rhs, piv):  # pragma: no cover - compiled
        # J x = rhs in place (J overwritten by its LU, rhs by x); False if J is singular
        n = rhs.shape[0]
        for c in range(n):
            p = c
            for i in range(c + 1, n):
                if abs(J[i, c]) > abs(J[p, c]):
                    p = i
            if J[p, c] == 0.0:
                return False
            piv[c] = p
            if p != c:
                for j in range(n):
                    J[c, j], J[p, j] = J[p, j], J[c, j]
                rhs[c], rhs[p] = rhs[p], rhs[c]
            for i in range(c + 1, n):
                f = J[i, c] / J[c, c]
                if f != 0.0:
                    for j in range(c + 1, n):
                        J[i, j] -= f * J[c, j]
                    rhs[i] -= f * rhs[c]
        for i in range(n - 1, -1, -1):
            acc = rhs[i]
            for j in range(i + 1, n):
                acc -= J[i, j] * rhs[j]
            rhs[i] = acc / J[i, i]
        return True

    @_numba.inlined()
    def _newton_solve(Ak, G2k, Gsk, Bu, dt, x, xmax, work, newton_tol, eps, max_iter
                      ):  # pragma: no cover - compiled
        # y = work[0] solving y − x − dt f(y, u) = 0 (f's input term Bu given); False where
        # the torch path would switch to Levenberg–Marquardt or the step ends above 10 tol
        y, r, y_try, r_try, f, yy, J, piv = work
        n = x.shape[0]
        tol = max(newton_tol, eps * RESIDUAL_TERMS) * (1.0 + xmax)
        _field(Ak, G2k, Bu, x, yy, f)
        for i in range(n):
            y[i] = x[i] + dt * f[i]
        _field(Ak, G2k, Bu, y, yy, f)
        rmax = 0.0
        for i in range(n):
            r[i] = y[i] - x[i] - dt * f[i]
            rmax = max(rmax, abs(r[i]))
        for _ in range(max_iter):
            if not rmax > tol:
                break
            bound = _newton_matrix(Ak, Gsk, dt, y, J)
            tol = max(tol, max(newton_tol, eps * (RESIDUAL_TERMS + bound)) * (1.0 + xmax))
            for i in range(n):
                r_try[i] = r[i]
            if not _lu_solve(J, r_try, piv):
                return False
            for i in range(n):
                y_try[i] = y[i] - r_try[i]
            _field(Ak, G2k, Bu, y_try, yy, f)
            m_try = 0.0
            for i in range(n):
                r_try[i] = y_try[i] - x[i] - dt * f[i]
                m_try = max(m_try, abs(r_try[i]))
            if not m_try < rmax:  # the torch path's Levenberg–Marquardt case
                return False
            for i in range(n):
                y[i], r[i] = y_try[i], r_try[i]
            rmax = m_try
        return rmax <= 10.0 * tol

    return True


@_numba.kernels
def _kernels(jit):
    _helpers()

    @jit
    def backward_euler_rollout(A, G2, Gs, Bm, dt, X, U, gains, alpha, Xref, Uout, ok,
                               newton_tol, eps, max_iter):  # pragma: no cover - compiled
        # X (B, N+1, n) with X[:, 0] set: fills X[:, 1:] and Uout (B, N, m) with the controls
        # applied, U_t (open loop: gains empty) or U_t + α k_t + K_t (x_t − Xref_t) for
        # gains = [k | K] (B, N, m, 1+n); member b uses the matrices [min(b, K − 1)] of A (K, n, n),
        # G2 (K, n, n²), Gs (K, n, n, n), Bm (K, n, m).  ok[b] = False where member b gave
        # up (its X, Uout then partly written).
        Bn, N, m = U.shape
        n = A.shape[1]
        closed = gains.shape[0] > 0
        dtype = X.dtype
        Bu = np.empty(n, dtype)
        work = (np.empty(n, dtype), np.empty(n, dtype), np.empty(n, dtype), np.empty(n, dtype),
                np.empty(n, dtype), np.empty(n * n, dtype), np.empty((n, n), dtype),
                np.empty(n, np.int64))
        for b in range(Bn):
            ok[b] = True
            k = min(b, A.shape[0] - 1)
            Ak, G2k, Gsk, Bk = A[k], G2[k], Gs[k], Bm[k]
            for t in range(N):
                x = X[b, t]
                for c in range(m):
                    acc = U[b, t, c]
                    if closed:
                        acc += alpha[b] * gains[b, t, c, 0]
                        for j in range(n):
                            acc += gains[b, t, c, 1 + j] * (x[j] - Xref[b, t, j])
                    Uout[b, t, c] = acc
                xmax = 0.0
                for i in range(n):
                    xmax = max(xmax, abs(x[i]))
                    acc = 0.0
                    for c in range(m):
                        acc += Bk[i, c] * Uout[b, t, c]
                    Bu[i] = acc
                if not _newton_solve(Ak, G2k, Gsk, Bu, dt, x, xmax, work, newton_tol, eps,
                                     max_iter):
                    ok[b] = False
                    break
                y = work[0]
                for i in range(n):
                    X[b, t + 1, i] = y[i]

    return backward_euler_rollout


def _covered(system) -> bool:
    """A model whose vector field the kernel evaluates: ``QuadraticSystem``'s own forward with a
    dense quadratic term, or a ``StackedQuadraticSystem``."""
    from torch_ilqr.systems.quadratic import DenseQuadraticTerm, QuadraticSystem
    from torch_ilqr.systems.stacked import StackedQuadraticSystem

    if type(system) is StackedQuadraticSystem:
        return True
    return (isinstance(system, QuadraticSystem)
            and type(system).forward is QuadraticSystem.forward
            and type(system.G) is DenseQuadraticTerm)


def _matrices(system) -> list:
    """[A (K, n, n), G (K, n, n²), G + Gᵀ in (j, k) (K, n, n, n), B (K, n, m)] of a covered
    model as NumPy arrays (K = 1 for one model; a stack's symmetrized term is its own ``Gs``)."""
    from torch_ilqr.systems.stacked import StackedQuadraticSystem

    if isinstance(system, StackedQuadraticSystem):
        K, n = system.A.shape[:2]
        arrays = (system.A, system.G3.reshape(K, n, n * n), system.Gs.reshape(K, n, n, n),
                  system.B)
    else:
        G3 = system.G.G3
        n = G3.shape[0]
        arrays = (system.A[None], G3.reshape(1, n, n * n), (G3 + G3.transpose(-1, -2))[None],
                  system.B[None])
    return [t.detach().contiguous().numpy() for t in arrays]


def _stepped(dyn):
    """The ``DiscretizedSystem`` whose steps ``dyn`` takes (the wrapped one of the thesis-
    linearization ablation, which only linearizes differently), or None."""
    from torch_ilqr.dynamics import DiscretizedSystem
    from torch_ilqr.dynamics.thesis import ThesisLinearization

    if isinstance(dyn, ThesisLinearization):
        dyn = dyn.inner
    return dyn if isinstance(dyn, DiscretizedSystem) else None


def covers(dyn) -> bool:
    """Whether ``dyn`` is a model the compiled path runs (whatever the inputs): backward Euler
    of a covered quadratic model with n <= MAX_STATES, numba installed."""
    dyn = _stepped(dyn)
    return (dyn is not None and dyn.method == "backward_euler" and _covered(dyn.system)
            and dyn.system.state_dim <= MAX_STATES and _kernels() is not None)


def applies(dyn, x0: Tensor, U: Tensor) -> bool:
    """Whether the compiled path can run ``dyn`` from x0 under U: ``covers(dyn)``, CPU
    float32/64 tensors of the model's dtype, no grad; for a stacked model x0 (K, n) and
    U (K, N, m), one row per member."""
    from torch_ilqr.systems.stacked import StackedQuadraticSystem

    if not covers(dyn):
        return False
    system = _stepped(dyn).system
    if isinstance(system, StackedQuadraticSystem) and not (
            x0.ndim == 2 and U.ndim == 3 and x0.shape[0] == U.shape[0] == system.batch_size):
        return False
    dtype = system.A.dtype
    return (all(t.device.type == "cpu" and t.dtype == dtype for t in (x0, U, system.A))
            and dtype in (torch.float32, torch.float64)
            and not (torch.is_grad_enabled()
                     and any(t.requires_grad for t in (x0, U, *system.parameters(),
                                                      *system.buffers()))))


def _run(dyn, X: Tensor, U: Tensor, gains: Tensor, alpha: Tensor, Xref: Tensor
         ) -> tuple[Tensor, Tensor]:
    """The kernel on X (B, N+1, n) (X[:, 0] set), U (B, N, m): (the controls applied (B, N, m),
    ok (B,) bool: False for a member that needs the torch path)."""
    dyn = _stepped(dyn)
    Uout = torch.empty(U.shape, dtype=U.dtype)
    ok = torch.empty(X.shape[0], dtype=torch.bool)
    arrays = [t.detach().contiguous().numpy() for t in (U, gains, alpha, Xref)]
    _kernels()(*_matrices(dyn.system), float(dyn.dt), X.numpy(), *arrays, Uout.numpy(),
               ok.numpy(), float(dyn.newton_tol), float(torch.finfo(X.dtype).eps),
               int(dyn.newton_max_iter))
    return Uout, ok


def failed_members(ok: Tensor) -> Tensor | None:
    """Indices of the members the kernel handed back (to run through torch), or None."""
    return None if bool(ok.all()) else (~ok).nonzero().squeeze(1)


def rollout(dyn, x0: Tensor, U: Tensor) -> Tensor:
    """X (..., N+1, n) of the backward-Euler rollout from x0 (..., n) under U (..., N, m),
    leading dims broadcast; the members the kernel hands back stepped by torch."""
    from torch_ilqr.dynamics import DiscreteDynamics

    N, n, m = U.shape[-2], x0.shape[-1], U.shape[-1]
    lead = torch.broadcast_shapes(x0.shape[:-1], U.shape[:-2])
    X = torch.empty(*lead, N + 1, n, dtype=x0.dtype)
    X[..., 0, :] = x0
    Xf, Uf = X.view(-1, N + 1, n), U.expand(*lead, N, m).reshape(-1, N, m)
    _, ok = _run(dyn, Xf, Uf, torch.empty(0, 0, 0, 0, dtype=x0.dtype),
                 torch.empty(0, dtype=x0.dtype), torch.empty(0, 0, 0, dtype=x0.dtype))
    bad = failed_members(ok)
    if bad is not None:
        Xf[bad] = DiscreteDynamics.rollout(_stepped(dyn).select(bad), Xf[bad, 0], Uf[bad])
    return X


def closed_loop(dyn, X: Tensor, U: Tensor, G: Tensor, alpha) -> tuple[Tensor, Tensor, Tensor]:
    """iLQR's forward pass: from X[:, 0], u_t = U_t + α k_t + K_t (x_t − X_t) with G = [k | K]
    (B, N, m, 1+n) and α a float or (B,); returns (X_new (B, N+1, n), U_new (B, N, m), ok (B,)),
    the rows where ok is False to be run by the torch path."""
    Bn = X.shape[0]
    Xn = torch.empty(X.shape, dtype=X.dtype)
    Xn[:, 0] = X[:, 0].detach()
    alpha = torch.as_tensor(alpha, dtype=X.dtype).expand(Bn)
    Un, ok = _run(dyn, Xn, U, G, alpha, X)
    return Xn, Un, ok
