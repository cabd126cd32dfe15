"""Lyapunov and Riccati solvers by the matrix sign function, and rank-revealing factors.

Dense float64 NumPy. Shapes: n state, m input, p output.

Both solvers run the scaled Newton iteration for the matrix sign function,
``X <- (X / mu + mu X^-1) / 2`` with ``mu = sqrt(||X||_F / ||X^-1||_F)`` (Kenney & Laub 1991):

* Lyapunov: ``sign([[A, W], [0, -A^T]]) = [[-I, 2X], [0, I]]`` for stable ``A``, where
  ``A X + X A^T + W = 0``; the off-diagonal block is updated alongside ``A_k`` (Roberts 1971;
  Benner & Quintana-Orti 1999). One iteration serves both Gramians, which share ``A``.
* Riccati: the stable invariant subspace of the Hamiltonian ``H = [[A, -G], [-H0, -A^T]]`` is
  the null space of ``sign(H) + I`` and equals ``range([I; X])`` (Roberts 1971; Byers 1987).
  The iteration runs on the symmetric ``J H`` so that the Hamiltonian structure is kept exactly.

One n x n (Lyapunov) or 2n x 2n (Riccati) inverse per step, 7-12 steps, all level-3 BLAS. At
n = 1000 on 2 cores (benchmarks/bench_reduction.py) the whole BT takes ~3-4 s and LQG-BT ~12 s,
against ~9 s for SciPy's two Bartels-Stewart Lyapunov solves and ~166 s for each of its
Schur-vector Riccati solves.

Every product and inverse here uses NumPy's BLAS on purpose. NumPy and SciPy wheels ship their
own OpenBLAS builds; alternating between them in a loop makes their spinning thread pools fight
for the cores (we measured up to 15x slow-downs on 2 cores).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

_EPS = np.finfo(np.float64).eps
_SIGN_SWITCH = 1e-4  # relative change after which one last, unscaled step reaches ~eps
_MAXITER = 100
_RESIDUAL_TOL = 1e-8  # relative residual above which a solve is reported as failed
_REFINE_ABOVE = 1e-12  # relative Riccati residual above which one Newton step refines X


class SignIterationError(ValueError):
    """The Newton sign iteration did not converge (eigenvalues on or near the imaginary axis)."""


def _sym(X: np.ndarray) -> np.ndarray:
    return 0.5 * (X + X.T)


def _rel_change(new: np.ndarray, old: np.ndarray) -> float:
    return np.linalg.norm(new - old, 1) / max(np.linalg.norm(new, 1), np.finfo(float).tiny)


def _newton_sign(
    X: np.ndarray,
    inverse: Callable[[np.ndarray], np.ndarray],
    on_step: Callable[[np.ndarray, float], float] | None = None,
) -> np.ndarray:
    """sign(X) by the norm-scaled Newton iteration.

    ``on_step(X_inv, mu)`` updates quantities carried along and returns their relative change,
    which joins the stopping test. Stops one unscaled step after the change fell below
    ``_SIGN_SWITCH``; quadratic convergence then gives an error near machine precision.
    """
    finishing = False
    for _ in range(_MAXITER):
        try:
            Xi = inverse(X)
        except np.linalg.LinAlgError as exc:
            raise SignIterationError("singular iterate in the sign iteration") from exc
        if not np.isfinite(Xi).all():
            raise SignIterationError("non-finite iterate in the sign iteration")
        mu = 1.0 if finishing else np.sqrt(np.linalg.norm(X) / np.linalg.norm(Xi))
        change = on_step(Xi, mu) if on_step is not None else 0.0
        X_new = 0.5 * (X / mu + mu * Xi)
        change = max(change, _rel_change(X_new, X))
        X = X_new
        if finishing:
            return X
        finishing = change <= _SIGN_SWITCH
    raise SignIterationError(f"the sign iteration did not converge in {_MAXITER} steps")


def _lyapunov_sign(A, W_c, W_o):
    """``lyapunov_pair`` without the residual check."""
    n = A.shape[0]
    X = None if W_c is None else _sym(W_c).copy()
    Y = None if W_o is None else _sym(W_o).copy()

    def on_step(Ai: np.ndarray, mu: float) -> float:
        nonlocal X, Y
        change = 0.0
        if X is not None:
            X_new = _sym(X / mu + mu * (Ai @ X @ Ai.T)) / 2
            change, X = max(change, _rel_change(X_new, X)), X_new
        if Y is not None:
            Y_new = _sym(Y / mu + mu * (Ai.T @ Y @ Ai)) / 2
            change, Y = max(change, _rel_change(Y_new, Y)), Y_new
        return change

    try:
        S = _newton_sign(A.copy(), np.linalg.inv, on_step)
    except SignIterationError as exc:
        raise ValueError(f"A is not stable (Hurwitz): {exc}") from exc
    off = np.linalg.norm(S + np.eye(n), 1)
    if off > 1e3 * n * np.sqrt(_EPS):
        raise ValueError(
            f"A is not stable (Hurwitz): sign(A) differs from -I by {off:.3g} in the 1-norm, so "
            "A has eigenvalues with nonnegative real part"
        )
    return (None if X is None else X / 2), (None if Y is None else Y / 2)


def lyapunov_pair(
    A: np.ndarray, W_c: np.ndarray | None, W_o: np.ndarray | None
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Solve ``A X + X A^T + W_c = 0`` and ``A^T Y + Y A + W_o = 0`` in one sign iteration.

    A (n, n) must be stable (all Re(lambda) < 0); W_c, W_o (n, n) symmetric, either may be None
    (its solution is then None). Raises ValueError when A is not stable or a relative residual
    (``lyapunov_residual``) exceeds 1e-8.
    """
    X, Y = _lyapunov_sign(A, W_c, W_o)
    hint = "eigenvalues of A too close to the imaginary axis?"
    if X is not None:
        X = _checked(X, lyapunov_residual(A, X, W_c), "Lyapunov", hint)
    if Y is not None:
        Y = _checked(Y, lyapunov_residual(A.T, Y, W_o), "Lyapunov", hint)
    return X, Y


def _checked(X: np.ndarray, residual: float, what: str, hint: str) -> np.ndarray:
    """X, unless its relative residual exceeds _RESIDUAL_TOL (then a ValueError)."""
    if not residual <= _RESIDUAL_TOL:
        raise ValueError(
            f"{what} solve failed: relative residual {residual:.3g} > {_RESIDUAL_TOL:g} ({hint})"
        )
    return X


def solve_lyapunov(A: np.ndarray, W: np.ndarray) -> np.ndarray:
    """X (n, n) with ``A X + X A^T + W = 0``; A (n, n) stable, W (n, n) symmetric."""
    return lyapunov_pair(A, W, None)[0]


def _hamiltonian_inverse(Z: np.ndarray) -> np.ndarray:
    """J H^-1 for symmetric Z = J H: since H^-1 = Z^-1 J, it is J Z^-1 J (symmetric)."""
    n = Z.shape[0] // 2
    Y = _sym(np.linalg.inv(Z))
    out = np.empty_like(Y)
    out[:n, :n], out[:n, n:] = -Y[n:, n:], Y[n:, :n]
    out[n:, :n], out[n:, n:] = Y[:n, n:], -Y[:n, :n]
    return out


def solve_riccati(A: np.ndarray, G: np.ndarray, H0: np.ndarray) -> np.ndarray:
    """Stabilizing X (n, n) with ``A^T X + X A - X G X + H0 = 0``.

    A (n, n); G, H0 (n, n) symmetric positive semidefinite (G = B R^-1 B^T, H0 = C^T C).
    Raises ValueError when the Hamiltonian has eigenvalues on or near the imaginary axis, or
    no stabilizing solution exists (e.g. (A, B) not stabilizable or (A, C) not detectable).
    """
    n = A.shape[0]
    Z = np.block([[-_sym(H0), -A.T], [-A, _sym(G)]])  # J H, symmetric
    try:
        Z = _newton_sign(Z, _hamiltonian_inverse)
    except SignIterationError as exc:
        raise ValueError(
            f"no stabilizing Riccati solution: {exc}; the Hamiltonian has eigenvalues on or near "
            "the imaginary axis ((A, B) not stabilizable or (A, C) not detectable)"
        ) from exc
    # sign(H) = -J Z; ([S12; S22 + I]) X = -[S11 + I; S21] in terms of the blocks of Z:
    lhs = np.vstack([Z[n:, n:], -Z[:n, n:] - np.eye(n)])
    rhs = np.vstack([np.eye(n) - Z[n:, :n], Z[:n, :n]])
    Qf, Rf = np.linalg.qr(lhs)
    if np.abs(np.diag(Rf)).min() <= n * _EPS * np.abs(np.diag(Rf)).max():
        raise ValueError(
            "no stabilizing Riccati solution: the stable invariant subspace of the Hamiltonian "
            "is not a graph [I; X] ((A, B) not stabilizable or (A, C) not detectable)"
        )
    X = _sym(np.linalg.solve(Rf, Qf.T @ rhs))
    X, residual = _refine_riccati(A, G, H0, X)
    hint = "(A, B) not stabilizable or (A, C) not detectable, or badly conditioned?"
    return _checked(X, residual, "Riccati", hint)


def _refine_riccati(A, G, H0, X) -> tuple[np.ndarray, float]:
    """One Newton (Kleinman) step when the residual is above _REFINE_ABOVE; keeps the better X.

    ``(A - G X)^T D + D (A - G X) + Res(X) = 0`` gives ``Res(X + D) = -D G D``.
    """
    residual = riccati_residual(A, G, H0, X)
    if residual <= _REFINE_ABOVE:
        return X, residual
    try:
        D = _lyapunov_sign((A - G @ X).T, A.T @ X + X @ A - X @ G @ X + H0, None)[0]
    except ValueError:  # X is not stabilizing; the residual check reports it
        return X, residual
    X_new = _sym(X + D)
    new_residual = riccati_residual(A, G, H0, X_new)
    return (X_new, new_residual) if new_residual < residual else (X, residual)


def lyapunov_residual(A: np.ndarray, X: np.ndarray, W: np.ndarray) -> float:
    """``||A X + X A^T + W||_F / (2 ||A||_F ||X||_F + ||W||_F)``."""
    num = np.linalg.norm(A @ X + X @ A.T + W)
    scale = 2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(W)
    return num / scale if scale > 0 else num


def riccati_residual(A: np.ndarray, G: np.ndarray, H0: np.ndarray, X: np.ndarray) -> float:
    """``||A^T X + X A - X G X + H0||_F / (2 ||A||_F ||X||_F + ||X G X||_F + ||H0||_F)``."""
    XGX = X @ G @ X
    num = np.linalg.norm(A.T @ X + X @ A - XGX + H0)
    scale = 2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(XGX) + np.linalg.norm(H0)
    return num / scale if scale > 0 else num


def psd_factor(X: np.ndarray, rtol: float) -> np.ndarray:
    """F (n, k) with ``X ~ F F^T``, columns by decreasing norm, from a symmetric PSD X (n, n).

    Rank-revealing (a Cholesky factor would fail on a semidefinite X): eigenvalues below
    ``rtol * lambda_max`` are dropped; clearly negative ones (below ``-sqrt(eps) * lambda_max``)
    mean the solve failed and raise ValueError. A zero X gives k = 0.
    """
    w, U = np.linalg.eigh(_sym(X))
    top = max(w[-1], 0.0)
    if w[0] < -np.sqrt(_EPS) * top:
        raise ValueError(
            f"Gramian is not positive semidefinite (eigenvalues in [{w[0]:.3g}, {w[-1]:.3g}])"
        )
    keep = w > rtol * top
    return (U[:, keep] * np.sqrt(w[keep]))[:, ::-1]
