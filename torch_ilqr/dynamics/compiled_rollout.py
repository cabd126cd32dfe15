"""Compiled (numba) open-loop backward-Euler rollout of a dense quadratic model
ẋ = A x + G (x ⊗ x) + B u (``QuadraticSystem`` with a ``DenseQuadraticTerm``: the ROMs of
``problems.reduce``), one loop over (member, step) instead of ~30 torch calls per Newton
iteration.  Used by ``DiscretizedSystem.rollout`` where ``applies``: numba installed, CPU,
float32/64, nothing requiring grad (a differentiable rollout stays on autograd), n <= MAX_STATES.

Each step solves r(y) = y − x − dt f(y, u) = 0 by the Newton iteration of
``DiscretizedSystem._newton`` with its start y = x + dt f(x, u) and its tolerance
(``newton_tolerance``: newton_tol (1 + max|x|), raised to the rounding floor
eps (3 + ‖dt f_y‖∞) (1 + max|x|)), the Newton matrix I − dt f_y(y) factored by Gaussian
elimination with partial pivoting.  Where a Newton step does not reduce max|r| (the torch
path then switches that member to Levenberg–Marquardt steps) or a step ends above 10 tol,
the kernel gives up and ``rollout`` returns None: the caller runs the torch rollout, so the
results are those of the torch path up to rounding within the Newton tolerance.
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
    global _field, _newton_matrix, _lu_solve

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

    return True


@_numba.kernels
def _kernels(jit):
    _helpers()

    @jit
    def backward_euler_rollout(A, G2, Gs, Bm, dt, X, U, newton_tol, eps, max_iter
                               ):  # pragma: no cover - compiled
        # X (B, N+1, n) with X[:, 0] set: fills X[:, 1:]; returns False where it gives up
        Bn, N, m = U.shape
        n = A.shape[0]
        dtype = X.dtype
        Bu, f, yy = np.empty(n, dtype), np.empty(n, dtype), np.empty(n * n, dtype)
        y, r, y_try, r_try = (np.empty(n, dtype), np.empty(n, dtype), np.empty(n, dtype),
                              np.empty(n, dtype))
        J, piv = np.empty((n, n), dtype), np.empty(n, np.int64)
        base_tol = max(newton_tol, eps * RESIDUAL_TERMS)
        for b in range(Bn):
            for t in range(N):
                x = X[b, t]
                xmax = 0.0
                for i in range(n):
                    xmax = max(xmax, abs(x[i]))
                    acc = 0.0
                    for c in range(m):
                        acc += Bm[i, c] * U[b, t, c]
                    Bu[i] = acc
                tol = base_tol * (1.0 + xmax)
                _field(A, G2, Bu, x, yy, f)
                for i in range(n):
                    y[i] = x[i] + dt * f[i]
                _field(A, G2, Bu, y, yy, f)
                rmax = 0.0
                for i in range(n):
                    r[i] = y[i] - x[i] - dt * f[i]
                    rmax = max(rmax, abs(r[i]))
                for _ in range(max_iter):
                    if not rmax > tol:
                        break
                    bound = _newton_matrix(A, Gs, dt, y, J)
                    tol = max(tol, max(newton_tol, eps * (RESIDUAL_TERMS + bound)) * (1.0 + xmax))
                    for i in range(n):
                        r_try[i] = r[i]
                    if not _lu_solve(J, r_try, piv):
                        return False
                    for i in range(n):
                        y_try[i] = y[i] - r_try[i]
                    _field(A, G2, Bu, y_try, yy, f)
                    m_try = 0.0
                    for i in range(n):
                        r_try[i] = y_try[i] - x[i] - dt * f[i]
                        m_try = max(m_try, abs(r_try[i]))
                    if not m_try < rmax:  # the torch path's Levenberg–Marquardt case
                        return False
                    for i in range(n):
                        y[i], r[i] = y_try[i], r_try[i]
                    rmax = m_try
                if not rmax <= 10.0 * tol:
                    return False
                for i in range(n):
                    X[b, t + 1, i] = y[i]
        return True

    return backward_euler_rollout


def applies(dyn, x0: Tensor, U: Tensor) -> bool:
    """Whether ``rollout`` can take the compiled path for the discretized ``dyn``."""
    from torch_ilqr.systems.quadratic import DenseQuadraticTerm, QuadraticSystem

    system = getattr(dyn, "system", None)
    return (dyn.method == "backward_euler" and isinstance(system, QuadraticSystem)
            and type(system).forward is QuadraticSystem.forward
            and type(system.G) is DenseQuadraticTerm
            and system.state_dim <= MAX_STATES
            and all(t.device.type == "cpu" and t.dtype == system.A.dtype
                    and t.dtype in (torch.float32, torch.float64)
                    for t in (x0, U, system.A))
            and not (torch.is_grad_enabled()
                     and any(t.requires_grad for t in (x0, U, *system.parameters(),
                                                      *system.buffers())))
            and _kernels() is not None)


def rollout(dyn, x0: Tensor, U: Tensor) -> Tensor | None:
    """X (..., N+1, n) of the backward-Euler rollout from x0 (..., n) under U (..., N, m),
    leading dims broadcast; None where the kernel gave up (module docstring)."""
    system = dyn.system
    N, n = U.shape[-2], x0.shape[-1]
    lead = torch.broadcast_shapes(x0.shape[:-1], U.shape[:-2])
    X = torch.empty(*lead, N + 1, n, dtype=x0.dtype)
    X[..., 0, :] = x0
    Xf, Uf = X.view(-1, N + 1, n), U.expand(*lead, N, U.shape[-1]).reshape(-1, N, U.shape[-1])
    G3 = system.G.G3.detach()
    arrays = [t.detach().contiguous().numpy() for t in (
        system.A, G3.reshape(n, n * n), G3 + G3.transpose(1, 2), system.B)]
    ok = _kernels()(*arrays, float(dyn.dt), Xf.numpy(), Uf.detach().contiguous().numpy(),
                    float(dyn.newton_tol), float(torch.finfo(x0.dtype).eps),
                    int(dyn.newton_max_iter))
    return X if ok else None
