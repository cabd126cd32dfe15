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

# the kernels' structured arguments and their code (compiled on first use)
from torch_ilqr.lq.compiled_kernels import (  # noqa: F401
    BLAS_MIN_N,
    BackwardPass,
    LQArrays,
    LQSolution,
    Workspace,
    build,
)

_kernels = _numba.kernels(build)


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
    dense = np.empty(0, np.int64)
    problem = LQArrays(A=_array(A, dt), ptr=dense, rows=dense, Av=np.empty((1, 1, 0), dt),
                       Bu=_array(Bu, dt), d=_array(d, dt), Q=_array(Qm, dt),
                       R=_array(_per_step(R), dt), Qf=_array(Qfm, dt), q=_array(q, dt),
                       r=_array(r, dt), qN=_array(qN, dt))
    R_model = _array(_per_step(R if R_model is None else R_model), dt)
    out = LQSolution(S=np.empty((Bn, N + 1, n, n), dt), s=np.empty((Bn, N + 1, n), dt),
                     G=np.empty((Bn, N, m, 1 + n), dt), dX=np.empty((Bn, N + 1, n), dt),
                     dU=np.empty((Bn, N, m), dt), ok=np.empty(Bn, np.bool_),
                     model=np.empty((Bn, 3), dt))
    _kernels().lq_sweep(problem, R_model, out)
    return tuple(torch.from_numpy(a) for a in out)


def linear_recursion(M: Tensor, c: Tensor, z0: Tensor) -> Tensor:
    """Z (B, N+1, n) with Z_0 = z0, Z_{t+1} = M_t Z_t + c_t; M (B, N, n, n), c (B, N, n)."""
    Bn, N, n = c.shape
    dt = np.float64 if c.dtype == torch.float64 else np.float32
    Z = np.empty((Bn, N + 1, n), dt)
    _kernels().linear_recursion(_array(M, dt), _array(c, dt), _array(z0, dt), Z)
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
    mu = np.zeros(Bn, dt) if mu is None else _array(mu.expand(Bn), dt)
    if pattern is None:
        dense = np.empty(0, np.int64)
        A_arrays = {"A": _array(A, dt), "ptr": dense, "rows": dense, "Av": np.zeros((1, 1, 1), dt)}
    else:
        ptr, rows = (np.ascontiguousarray(t.numpy(), dtype=np.int64)
                     for t in (pattern.ptr, pattern.rows))
        A_arrays = {"A": np.zeros((1, 1, 1, 1), dt), "ptr": ptr, "rows": rows, "Av": _array(A, dt)}
    problem = LQArrays(**A_arrays, Bu=_array(Bu, dt), d=np.zeros((1, N, n), dt),
                       Q=_array(Qm, dt), R=_array(_per_step(R), dt), Qf=_array(Qfm, dt),
                       q=_array(q, dt), r=_array(r, dt), qN=_array(qN, dt))
    out = BackwardPass(G=np.empty((Bn, N, m, 1 + n), dt), d12=np.empty((Bn, 2), dt),
                       pd=np.empty(Bn, np.bool_), finite=np.empty(Bn, np.bool_),
                       S0=np.empty((Bn if with_value else 0, n, n), dt))
    _kernels().riccati_sweep(problem, mu, out)
    G, d12, pd, finite = (torch.from_numpy(a) for a in out[:4])
    result = (G, d12[:, 0], d12[:, 1], pd, finite)
    return (*result, torch.from_numpy(out.S0)) if with_value else result
