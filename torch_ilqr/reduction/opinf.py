"""Operator inference (Peherstorfer & Willcox 2016): a quadratic ROM learned from data, NumPy.

Shapes: r reduced order, m inputs, k samples; reduced states Xr (k, r), their time
derivatives dXr (k, r), inputs U (k, m); the ROM ``x_r' = A x_r + G3(x_r, x_r) + B u`` with
A (r, r), G3 (r, r, r) symmetric in its last two indices, B (r, m).

The regression (the same as PyPI ``opinf``'s ``L2Solver``):
``min_O ||D Oᵀ - dXr||_F² + λ² ||O||_F²`` with the data matrix ``D = [Xr, Xr ⊛ Xr, U]`` (k, d),
``Xr ⊛ Xr`` the r(r+1)/2 distinct products ``x_i x_j`` (i >= j), and ``O = [A, H, B]``.
Solved as the stacked least-squares problem ``[D; λ I] Oᵀ = [dXr; 0]`` (``numpy.linalg.lstsq``).

Derivatives: the FOM here is stepped by backward Euler, ``x_{k+1} = x_k + dt f(x_{k+1}, u_k)``,
so ``(x_{k+1} - x_k) / dt`` is the exact derivative at the sample ``(x_{k+1}, u_k)``
(``backward_differences``); projected on an orthonormal basis it is exactly ``Vᵀ f``.

Regularizer rule (``select_regularization``): fit for every λ (or (λ_linear, λ_quadratic)
pair: one weight for A and B, one for G) of a log grid and keep the one
whose ROM, stepped by backward Euler from the validation trajectory's first state under its
inputs, has the smallest relative error against it (blown-up ROMs score inf).  A choice that
cannot be trusted (``fit_diagnosis``: no better than predicting x_r = 0, or at the largest λ
of the grid, where the operators are shrunk towards a ROM without dynamics) is warned about.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torch_ilqr._internal.validation import warn_at_caller
from torch_ilqr.reduction._checks import as_float_array, as_matrix
from torch_ilqr.reduction.projection import ReductionWarning


@dataclass(frozen=True)
class QuadraticOperators:
    """A (r, r), G3 (r, r, r), B (r, m) of ``x' = A x + G3(x, x) + B u``; the λ used."""

    A: np.ndarray
    G3: np.ndarray
    B: np.ndarray
    regularization: float | tuple[float, float] = 0.0

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x' (..., r) for x (..., r), u (..., m)."""
        return x @ self.A.T + np.einsum("abc,...b,...c->...a", self.G3, x, x) + u @ self.B.T


def _pairs(r: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i, j), i >= j, of the distinct quadratic monomials, ordered as opinf's."""
    i, j = np.tril_indices(r)
    return i, j


def data_matrix(Xr: np.ndarray, U: np.ndarray) -> np.ndarray:
    """D = [Xr, Xr ⊛ Xr, U] (k, r + r(r+1)/2 + m)."""
    i, j = _pairs(Xr.shape[1])
    return np.hstack([Xr, Xr[:, i] * Xr[:, j], U])


def _unpack(O: np.ndarray, r: int, m: int, lam: float) -> QuadraticOperators:
    A, H, B = O[:, :r], O[:, r:-m], O[:, O.shape[1] - m:]
    i, j = _pairs(r)
    G3 = np.zeros((r, r, r))
    G3[:, i, j] += 0.5 * H
    G3[:, j, i] += 0.5 * H   # the diagonal i = j receives both halves
    return QuadraticOperators(A, G3, B, lam)


def _check_data(Xr, dXr, U):
    Xr, dXr, U = as_matrix(Xr, "states"), as_matrix(dXr, "derivatives"), as_matrix(U, "inputs")
    k, r = Xr.shape
    if dXr.shape != (k, r):
        raise ValueError(f"derivatives must have the shape of states {(k, r)}, got {dXr.shape}")
    if U.shape[0] != k or U.shape[1] == 0:
        raise ValueError(f"inputs must have shape ({k}, m), m >= 1, got {U.shape}")
    return Xr, dXr, U


def _penalty(regularization, r: int, m: int) -> np.ndarray:
    """The (d,) diagonal of the Tikhonov matrix for λ or (λ_linear, λ_quadratic)."""
    lam = np.broadcast_to(np.asarray(regularization, dtype=np.float64), (2,)) \
        if np.ndim(regularization) == 0 else np.asarray(regularization, dtype=np.float64)
    if lam.shape != (2,) or not (lam >= 0).all():
        raise ValueError(f"regularization must be λ >= 0 or a pair (λ_linear, λ_quadratic) "
                         f">= 0, got {regularization!r}")
    q = r * (r + 1) // 2
    return np.concatenate([np.full(r, lam[0]), np.full(q, lam[1]), np.full(m, lam[0])])


def operator_inference(states, derivatives, inputs, regularization=0.0) -> QuadraticOperators:
    """The quadratic ROM fitted to samples (states (k, r), derivatives (k, r), inputs (k, m))
    by L2-regularized least squares (module docstring). ``regularization``: λ >= 0 for every
    entry, or a pair (λ_linear for A and B, λ_quadratic for G), as is common practice."""
    Xr, dXr, U = _check_data(states, derivatives, inputs)
    r, m = Xr.shape[1], U.shape[1]
    diag = _penalty(regularization, r, m)
    D = data_matrix(Xr, U)
    if diag.any():
        D = np.vstack([D, np.diag(diag)])
        dXr = np.vstack([dXr, np.zeros((D.shape[1], r))])
    Ot, *_ = np.linalg.lstsq(D, dXr, rcond=None)
    lam = regularization if np.ndim(regularization) == 0 else tuple(regularization)
    return _unpack(Ot.T, r, m, lam)


def backward_differences(X, U, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of one backward-Euler trajectory X (N+1, n) under U (N, m): states
    ``x_{k+1}`` (N, n), derivatives ``(x_{k+1} - x_k) / dt`` (N, n), inputs ``u_k`` (N, m)."""
    X, U = as_matrix(X, "X"), as_matrix(U, "U")
    if U.shape[0] != X.shape[0] - 1:
        raise ValueError(f"U must have {X.shape[0] - 1} rows (one per step of X), got {U.shape}")
    return X[1:], (X[1:] - X[:-1]) / dt, U


def trajectory_samples(X, U, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``backward_differences`` of T trajectories X (T, N+1, n) under U (T, N, m), stacked:
    states (T N, n), derivatives (T N, n), inputs (T N, m)."""
    X, U = as_float_array(X, "X", 3), as_float_array(U, "U", 3)
    if X.ndim != 3 or U.ndim != 3 or U.shape[:2] != (X.shape[0], X.shape[1] - 1):
        raise ValueError(f"X must be (T, N+1, n) and U (T, N, m) with the same T and N, got "
                         f"{X.shape} and {U.shape}")
    samples = [backward_differences(x, u, dt) for x, u in zip(X, U, strict=True)]
    return tuple(np.vstack(part) for part in zip(*samples, strict=True))


@dataclass(frozen=True)
class OpInfFit:
    """A learned ROM on a basis: its operators, {λ: validation error} of the grid, and why the
    fit cannot be trusted (``fit_diagnosis``), or None."""

    operators: QuadraticOperators
    scores: dict
    diagnosis: str | None


def opinf_rom(samples, basis, validation, *, grid=None) -> OpInfFit:
    """Operator inference of the reduced model in the coordinates x_r = Wᵀ x.

    samples: full-state (states (k, n), derivatives (k, n), inputs (k, m)), e.g. from
    ``trajectory_samples``; basis: W (n, r) (for a Galerkin POD basis, W = E V, the reduced
    derivatives are then exactly Wᵀ f); validation: (X (N+1, n) full states, U (N, m), dt).
    λ by ``select_regularization`` on the validation run restricted alike (which warns about a
    fit that cannot be trusted; the reason is also ``diagnosis``)."""
    states, derivatives, inputs = samples
    W = as_matrix(basis, "basis")
    X_val, U_val, dt = validation
    Xr_val = as_matrix(X_val, "validation states") @ W
    ops, scores = select_regularization(states @ W, derivatives @ W, inputs,
                                        (Xr_val, U_val, dt), grid=grid)
    return OpInfFit(ops, scores, fit_diagnosis(scores, ops.regularization,
                                               validation_states=Xr_val))


def simulate_backward_euler(ops: QuadraticOperators, x0, U, dt: float, *, tol: float = 1e-12,
                            max_newton: int = 20) -> np.ndarray:
    """States (N+1, r) of ``x_{k+1} = x_k + dt f(x_{k+1}, u_k)`` (Newton per step); rows
    after a failed step (non-finite or no Newton convergence) are nan."""
    x = np.asarray(x0, dtype=np.float64).copy()
    U = np.asarray(U, dtype=np.float64)
    r = x.shape[0]
    out = np.full((U.shape[0] + 1, r), np.nan)
    out[0] = x
    Gs = ops.G3 + ops.G3.transpose(0, 2, 1)
    eye = np.eye(r)
    for k, u in enumerate(U):
        base, y = x + dt * (ops.B @ u), x.copy()
        for _ in range(max_newton):
            res = y - base - dt * (ops.A @ y + np.einsum("abc,b,c->a", ops.G3, y, y))
            J = eye - dt * (ops.A + np.einsum("abc,c->ab", Gs, y))
            step = np.linalg.solve(J, res)
            y = y - step
            if not np.isfinite(y).all():
                return out
            if np.linalg.norm(step) <= tol * (1.0 + np.linalg.norm(y)):
                break
        else:
            return out
        x = y
        out[k + 1] = x
    return out


def select_regularization(states, derivatives, inputs, validation, *, grid=None
                          ) -> tuple[QuadraticOperators, dict]:
    """Operator inference with λ chosen on a validation trajectory (module docstring).

    validation: (Xv (N+1, r) reduced states, Uv (N, m) inputs, dt). grid: λ values or
    (λ_linear, λ_quadratic) pairs (default 10^-8 .. 10^4, one per decade). Returns the best
    fit (the first of equal scores) and {λ: validation error}.
    """
    Xv, Uv, dt = validation
    Xv = as_matrix(Xv, "validation states")
    grid = list(np.logspace(-8, 4, 13)) if grid is None else list(grid)
    scores, best, best_err = {}, None, np.inf
    for lam in grid:
        key = float(lam) if np.ndim(lam) == 0 else tuple(float(v) for v in lam)
        ops = operator_inference(states, derivatives, inputs, key)
        pred = simulate_backward_euler(ops, Xv[0], Uv, dt)
        err = float(np.linalg.norm(pred - Xv) / np.linalg.norm(Xv))
        scores[key] = err if np.isfinite(err) else np.inf
        if best is None or scores[key] < best_err:
            best, best_err = ops, scores[key]
    problem = fit_diagnosis(scores, best.regularization, validation_states=Xv)
    if problem is not None:
        warn_at_caller(f"operator inference (r = {Xv.shape[1]}): {problem}", ReductionWarning)
    return best, scores


# a fit whose validation error is above this share of a trivial prediction's explains less
# than a tenth of what that prediction misses
TRIVIAL_SHARE = 0.9


def fit_diagnosis(scores: dict, chosen, *, validation_states=None) -> str | None:
    """Why the fit ``select_regularization`` chose from ``scores`` ({λ: validation error})
    cannot be trusted, or None.

    Untrusted: every λ blew up; the best relative error exceeds ``TRIVIAL_SHARE`` times a
    trivial prediction's: x_r(t) = 0 (error 1) or, given the validation states Xv (N+1, r),
    the persistence x_r(t) = x_r(0); or ``chosen`` sits at the largest value of the grid in a
    component that the grid varies (the best λ may lie beyond it, and a large λ shrinks
    A, G, B towards a ROM with no dynamics and no input, whose error is then ≈ 1 at every
    order).
    """
    best = min(scores.values())
    baseline = 1.0
    if validation_states is not None:
        Xv = np.asarray(validation_states, dtype=np.float64)
        baseline = min(baseline, float(np.linalg.norm(Xv - Xv[0]) / np.linalg.norm(Xv)))
    if not np.isfinite(best):
        return "every regularizer of the grid gave a ROM that blew up on the validation run"
    if best > TRIVIAL_SHARE * baseline:
        return (f"the best validation error {best:.3g} is hardly better than a trivial "
                f"prediction's ({baseline:.3g}: x_r = 0 or x_r(t) = x_r(0)) (λ = {chosen})")
    keys = np.atleast_2d(np.array(list(scores), dtype=np.float64).reshape(len(scores), -1))
    at = np.atleast_1d(np.asarray(chosen, dtype=np.float64))
    edge = [i for i in range(keys.shape[1])
            if np.unique(keys[:, i]).size > 1 and at[i] >= keys[:, i].max()]
    if edge:
        return (f"λ = {chosen} is the largest of the grid in component(s) {edge}: the optimum "
                "may lie beyond the grid (extend it), and the operators it weighs are shrunk "
                "towards zero")
    return None
