"""Proper orthogonal decomposition (POD) of snapshot data, NumPy float64.

Shapes: snapshots X (n, k), n states, k snapshots; a Projection holds V = W (n, r).

POD maximizes the captured snapshot energy ``Σ_j ||V Vᵀ E x_j||_E²`` over E-orthonormal
V (``Vᵀ E V = I``; E = I by default). Two equivalent computations:

* "svd": ``Lᵀ X = U S Yᵀ`` with ``E = L Lᵀ`` (Cholesky; L = I without E), ``V = L⁻ᵀ U_r``;
* "snapshots" (Sirovich's method of snapshots, for tall data n >> k): the k x k correlation
  matrix ``K = Xᵀ E X = Y S² Yᵀ``, ``V = X Y_r S_r⁻¹``; it squares the condition number, so
  modes with ``s_i < sqrt(eps) s_1`` are inaccurate (and dropped).

The returned Projection has ``kind="pod"``, V = W (with E: the descriptor convention
``Wᵀ E V = I``, ``Projection.explicit()`` gives the test basis E V of the explicit system),
``singular_values`` the POD singular values s (all min(n, k) of them, so that
``Σ s_i² = ||X||_E,F²``) and ``captured_energy(r)``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse

from torch_ilqr._internal.validation import warn_at_caller
from torch_ilqr.reduction._checks import as_float_array, as_matrix, check_order
from torch_ilqr.reduction.projection import Projection, ReductionWarning

_EPS = np.finfo(np.float64).eps
POD_METHODS = ("auto", "svd", "snapshots")
TALL = 4  # "auto" uses the method of snapshots when n > TALL * k


def _mass(E, n: int):
    if E is None:
        return None
    if scipy.sparse.issparse(E):
        E = scipy.sparse.csr_matrix(E, dtype=np.float64)
    else:
        E = as_matrix(E, "E")
    if E.shape != (n, n):
        raise ValueError(f"E must have shape ({n}, {n}) like the snapshots' rows, got {E.shape}")
    return E


def _modes_svd(X, E):
    """(U (n, q) E-orthonormal, s (min(n, k),)) by a thin SVD of Lᵀ X."""
    if E is None:
        U, s, _ = np.linalg.svd(X, full_matrices=False)
        return U, s
    E = E.toarray() if scipy.sparse.issparse(E) else E
    try:
        L = scipy.linalg.cholesky(0.5 * (E + E.T), lower=True)
    except np.linalg.LinAlgError as exc:
        raise ValueError("E must be symmetric positive definite") from exc
    U, s, _ = np.linalg.svd(L.T @ X, full_matrices=False)
    return scipy.linalg.solve_triangular(L.T, U, lower=False), s


def _modes_snapshots(X, E):
    """The method of snapshots: eigenvectors of Xᵀ E X (k, k)."""
    EX = X if E is None else np.asarray(E @ X)
    K = X.T @ EX
    w, Y = np.linalg.eigh(0.5 * (K + K.T))
    w, Y = np.clip(w[::-1], 0.0, None), Y[:, ::-1]
    s = np.sqrt(w)
    keep = s > np.sqrt(_EPS) * max(s[0], np.finfo(float).tiny)
    V = (X @ Y[:, keep]) / s[keep]
    return V, s[: min(X.shape)]


def pod(snapshots, order: int, *, E=None, method: str = "auto",
        rank_tol: float | None = None) -> Projection:
    """POD basis of order r of the snapshot matrix X (n, k) (columns are states).

    Parameters
    ----------
    snapshots : (n, k) array-like or torch tensor
        The snapshots, e.g. FOM trajectories side by side (no centring is done).
    order : int
        r, 1 <= r <= n; capped at the numerical rank with a ReductionWarning.
    E : (n, n) symmetric positive definite, dense or scipy.sparse, optional
        Mass matrix of the inner product ``<x, y>_E = xᵀ E y`` (None: Euclidean).
    method : "auto", "svd" or "snapshots"
        See the module docstring; "auto" takes "snapshots" when n > 4 k.
    rank_tol : float, optional
        Singular values below ``rank_tol * s_1`` count as zero (default n * eps for "svd",
        sqrt(eps) for "snapshots").

    Returns
    -------
    Projection
        kind "pod", V = W (n, r) with ``Vᵀ E V = I``; ``E`` set when given.
    """
    X = as_matrix(snapshots, "snapshots")
    n, k = X.shape
    if n == 0 or k == 0:
        raise ValueError(f"snapshots must be a non-empty (n, k) matrix, got shape {X.shape}")
    order = check_order(order, n)
    if method not in POD_METHODS:
        raise ValueError(f"method must be one of {POD_METHODS}, got {method!r}")
    E = _mass(E, n)
    if method == "auto":
        method = "snapshots" if n > TALL * k else "svd"
    U, s = _modes_svd(X, E) if method == "svd" else _modes_snapshots(X, E)
    tol = (n * _EPS if method == "svd" else np.sqrt(_EPS)) if rank_tol is None else rank_tol
    if not s.size or s[0] == 0:
        raise ValueError("snapshots are all zero: POD has no modes")
    q = min(int(np.count_nonzero(s > tol * s[0])), U.shape[1])
    U = U[:, :q]
    if order > q:
        warn_at_caller(f"order {order} exceeds the numerical rank {q} of the snapshots; "
                      f"using order {q}", ReductionWarning)
        order = q
    return Projection(U, U, s, "pod", _right=U, _left=U, E=E).truncate(order)


def pod_projection(trajectories, order: int, *, E=None, method: str = "auto") -> Projection:
    """The POD projection of every state in ``trajectories`` (..., n), e.g. T trajectories
    (T, N+1, n), for the explicit system ``x' = E⁻¹ f(x, u)``: V (n, r) with ``Vᵀ E V = I``
    and the Galerkin test basis W = E V (n, r), so ``Wᵀ V = I`` (``pod(...).explicit()``, the
    snapshots X (n, T (N+1)) side by side).  E (n, n) the mass matrix (None: Euclidean)."""
    states = as_float_array(trajectories, "trajectories", 2)
    return pod(states.reshape(-1, states.shape[-1]).T, order, E=E, method=method).explicit()
