"""Backward-Euler steps of a general sparse quadratic descriptor model (``SparseQuadraticSystem``)
E ẋ = A x + H (x ⊗ x) + B u: the Newton iteration and the step's Jacobians.

One step solves R(y) = (E − dt A) y − dt q(y) − (E x + dt B u) = 0, q(y) = H (y ⊗ y), with
Newton matrices M(y) = E − dt (A + J_q(y)) factored by SciPy's SuperLU.  The fill-reducing
column order is computed once per pattern (by the first factorization: MMD on Aᵀ + A for a
structurally symmetric pattern, as finite elements give, else COLAMD) and reused with
``permc_spec="NATURAL"`` by every later factorization (20 % faster at n = 10⁵, same fill).
Two modes (``MODES``):
  "simplified": one LU of M₀ = E − dt A per dt, reused by every step and member (chord
      iteration, linear convergence at rate ~‖M₀⁻¹ dt J_q‖); a member whose increments stop
      contracting restarts with full Newton;
  "newton": one LU of M(y) per iteration and member (quadratic convergence).
DEFAULT_MODE is "newton", the faster on the 2-D Burgers benchmark (benchmarks/
bench_sparse_models.py, 100 steps, dt = 0.01, ν = 0.01, loaded 2-core machine): n = 10⁴ took
20 s with 290 Newton iterations against 32 s and 2994 chord iterations (195 fallbacks to Newton)
simplified; at n = 961, 3.7 s against 8.5 s.  The chord rate is poor when convection dominates.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
import torch
from torch import Tensor

from torch_ilqr._internal.validation import to_numpy
from torch_ilqr.systems.sparse_quadratic import _check_dense_size, _row_sums, factor

if TYPE_CHECKING:
    from torch_ilqr.systems.sparse_quadratic import SparseQuadraticSystem

MODES = ("simplified", "newton")
DEFAULT_MODE = "newton"

# polynomial extrapolation from x_k, x_{k-1}, ..., x_{k-d} to x_{k+1}, by degree d
_EXTRAPOLATION = {1: (2.0, -1.0), 2: (3.0, -3.0, 1.0), 3: (4.0, -6.0, 4.0, -1.0)}


def _columns(t: Tensor) -> np.ndarray:
    """(b, n) tensor -> float64 (n, b) array."""
    return np.ascontiguousarray(to_numpy(t.detach()).astype(np.float64, copy=False).T)


def _is_structurally_symmetric(M: scipy.sparse.csc_matrix) -> bool:
    P = abs(M).astype(bool).astype(np.int8)
    return (P != P.T).nnz == 0


class PatternFactor:
    """A SuperLU factor of M P (P = I[:, order], or None for the factor of M itself)."""

    def __init__(self, lu, order: np.ndarray | None):
        self.lu, self.order = lu, order

    def solve(self, b: np.ndarray, trans: str = "N") -> np.ndarray:
        """M⁻¹ b or, with trans="T", M⁻ᵀ b, for b (n,) or (n, k)."""
        if self.order is None:
            return self.lu.solve(b, trans=trans)
        if trans == "T":  # (M P)ᵀ x = Pᵀ b
            return self.lu.solve(np.ascontiguousarray(b[self.order]), trans="T")
        z = self.lu.solve(b)
        out = np.empty_like(z)
        out[self.order] = z  # M P z = b with x = P z
        return out


class PatternFactorizer:
    """SuperLU factorizations of matrices that share one sparsity pattern, with the column
    order of the first one reused (``factorizations`` counts them)."""

    def __init__(self, name: str):
        self.name, self.order, self.factorizations = name, None, 0

    def __call__(self, M) -> PatternFactor:
        """The factor of a sparse (n, n) M; ValueError naming M when it is singular."""
        M = scipy.sparse.csc_matrix(M)
        self.factorizations += 1
        first = self.order is None
        spec = ("MMD_AT_PLUS_A" if _is_structurally_symmetric(M) else "COLAMD") if first \
            else "NATURAL"
        try:
            lu = scipy.sparse.linalg.splu(M if first else M[:, self.order], permc_spec=spec)
        except RuntimeError as exc:
            raise ValueError(f"{self.name} is singular (SuperLU: {exc})") from exc
        if first:
            self.order = np.argsort(lu.perm_c)  # M[:, order] needs no further permutation
            return PatternFactor(lu, None)
        return PatternFactor(lu, self.order)


def newton_matrix(M0, kron, dt: float, K_values: np.ndarray) -> scipy.sparse.csc_matrix:
    """M(y) = M₀ − 2 dt K(y) = E − dt (A + J_q(y)) (CSC) from K(y)'s values (|P|,)."""
    return (M0 - (2.0 * dt) * kron.matrix(K_values)).tocsc()


class SparseBackwardEulerNewton:
    """Newton's method for backward-Euler steps of a ``SparseQuadraticSystem`` (module
    docstring), batched over members; built by ``system.backward_euler_newton(dt, batch)``.

    Holds M₀ = E − dt A (CSC) and its LU (``simplified``), the column order of the Newton
    matrices, and the rounding floor's constants.  ``factorizations`` and ``solves`` count work.
    """

    def __init__(self, system: SparseQuadraticSystem, dt: float, mode: str = "auto"):
        mode = DEFAULT_MODE if mode == "auto" else mode
        if mode not in MODES:
            raise ValueError(f"mode must be 'auto' or one of {MODES}, got {mode!r}")
        self.system, self.dt, self.mode = system, float(dt), mode
        self.E = system.E.tocsc()
        self.M0 = (self.E - self.dt * system.A_sparse).tocsc()
        self.factor = PatternFactorizer("the Newton matrix E - dt (A + J_H)")
        self._lu0 = None
        self._inv_norm = None
        self.Bd = to_numpy(system.B.detach()).astype(np.float64)
        self.norms = (scipy.sparse.linalg.norm(self.E, np.inf),
                      self.dt * scipy.sparse.linalg.norm(system.A_sparse, np.inf),
                      self.dt * float(system.kron.abs_row_sum.max(initial=0.0)))
        self.solves = 0

    @property
    def factorizations(self) -> int:
        return self.factor.factorizations

    def lu0(self):
        """The LU of M₀ = E − dt A (factored on first use)."""
        if self._lu0 is None:
            self._lu0 = factor(self.M0, "E - dt A")
        return self._lu0

    def inverse_norm(self) -> float:
        """‖M₀⁻¹‖∞ estimated by Higham's 1-norm estimator on M₀⁻ᵀ (a few solves, once)."""
        if self._inv_norm is None:
            lu, n = self.lu0(), self.M0.shape[0]
            op = scipy.sparse.linalg.LinearOperator(
                (n, n), matvec=lambda v: lu.solve(np.asarray(v, float).ravel(), trans="T"),
                rmatvec=lambda v: lu.solve(np.asarray(v, float).ravel()), dtype=np.float64)
            self._inv_norm = float(scipy.sparse.linalg.onenormest(op)) if n > 1 else float(
                abs(1.0 / self.M0[0, 0]))
        return self._inv_norm

    def tolerance(self, X: np.ndarray, newton_tol: float, eps: float) -> np.ndarray:
        """tol (b,) = max(newton_tol, floor) (1 + max|x|): floor = eps ‖M₀⁻¹‖∞ (‖E‖∞ +
        dt ‖A‖∞ + dt max_i Σ|H_i·| max|x|), the rounding level of an increment M⁻¹R
        (R's rounding over ‖M⁻¹‖; M₀ stands in for the nearby M(y))."""
        xmax = np.abs(X).max(axis=0)
        e, a, h = self.norms
        floor = eps * self.inverse_norm() * (e + a + h * xmax)
        return np.maximum(newton_tol, floor) * (1.0 + xmax)

    def residual(self, Y: np.ndarray, C0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R(Y) (n, b), K(Y)'s values (|P|, b)) for the columns of Y."""
        kron = self.system.kron
        K = kron.values(Y)
        q = np.zeros_like(Y)
        _row_sums(K * Y[kron.indices], kron.indptr, q)
        return np.asarray(self.M0 @ Y) - self.dt * q - C0, K

    def _increments(self, R: np.ndarray, K: np.ndarray, simplified: bool) -> np.ndarray:
        self.solves += R.shape[1]
        if simplified:
            return self.lu0().solve(R)
        D = np.empty_like(R)
        for b in range(R.shape[1]):
            M = newton_matrix(self.M0, self.system.kron, self.dt, K[:, b])
            D[:, b] = self.factor(M).solve(R[:, b])
        return D

    def _iterate(self, Y, C0, tol, max_iter: int, simplified: bool):
        """Iterate the members (columns of Y, in place) until their increments are small:
        max|δ| <= tol or θ/(1 − θ) max|δ| <= tol, θ = max|δ| / max|δ_prev| < 1 (the remaining
        error's estimate, Hairer & Wanner §IV.8).  A non-finite member stops; in the
        simplified mode so does one with θ >= 1.  Returns (converged (b,), iterations)."""
        b = Y.shape[1]
        active, done = np.ones(b, bool), np.zeros(b, bool)
        prev = np.full(b, np.inf)
        its = 0
        for _ in range(max_iter):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            its += 1
            R, K = self.residual(Y[:, idx], C0[:, idx])
            D = self._increments(R, K, simplified)
            Y[:, idx] -= D
            dmax = np.abs(D).max(axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                theta = np.where(np.isfinite(prev[idx]), dmax / prev[idx], np.inf)
                estimate = np.where(theta < 1, theta / (1 - theta) * dmax, np.inf)
            finite = np.isfinite(dmax) & np.isfinite(Y[:, idx]).all(axis=0)
            conv = finite & ((dmax <= tol[idx]) | (estimate <= tol[idx]))
            stalled = np.isfinite(prev[idx]) & (theta >= 1) if simplified else False
            stop = conv | ~finite | stalled
            done[idx[conv]] = True
            active[idx[stop]] = False
            prev[idx] = dmax
        return done, its

    def solve(self, x: Tensor, u: Tensor, guess: Tensor | None, newton_tol: float,
              max_iter: int, out: Tensor | None = None,
              previous: tuple[Tensor, ...] = ()) -> tuple[Tensor, int]:
        """y (b, n) with R(y) = 0 from x (b, n), u (b, m) and the iterations run; y written to
        ``out`` when given.  Starts from ``guess``, or the polynomial extrapolation through x
        and ``previous`` (1–3 earlier states, newest first), or x.  Tolerance ``tolerance``
        (floored at the dtype's rounding level).  A member that does not converge in
        ``max_iter`` iterations (both modes) gets NaN."""
        X, U = _columns(x), _columns(u)
        C0 = np.asarray(self.E @ X) + self.dt * (self.Bd @ U)
        if guess is not None:
            Y0 = _columns(guess)
        elif previous:
            coefficients = _EXTRAPOLATION[len(previous)]
            Y0 = coefficients[0] * X
            for c, p in zip(coefficients[1:], previous, strict=True):
                Y0 += c * _columns(p)
        else:
            Y0 = X.copy()
        tol = self.tolerance(X, newton_tol, torch.finfo(x.dtype).eps)
        Y = Y0.copy()
        simplified = self.mode == "simplified"
        done, its = self._iterate(Y, C0, tol, max_iter, simplified)
        if simplified and not done.all():  # restart the stalled members with full Newton
            redo = np.flatnonzero(~done)
            Yr = Y0[:, redo].copy()
            done_r, its_r = self._iterate(Yr, C0[:, redo], tol[redo], max_iter, False)
            Y[:, redo], done[redo] = Yr, done_r
            its += its_r
        Y[:, ~done] = np.nan
        y = torch.from_numpy(np.ascontiguousarray(Y.T)).to(x)
        if out is not None:
            out.copy_(y)
            return out, its
        return y, its


class SparseBackwardEulerLinearization:
    """Backward-Euler step Jacobians A_k = M_k⁻¹ E (n, n), B_k = M_k⁻¹ dt B (n, m) with
    M_k = E − dt (A + J_q(x_{k+1})), one LU per step/member (factored here), applied to
    vectors in O(nnz(L + U)); ``dense`` forms them at small n (DENSE_JACOBIAN_MAX)."""

    def __init__(self, system: SparseQuadraticSystem, x_next: Tensor, dt: float):
        self.system, self.dt = system, float(dt)
        self.lead, n = x_next.shape[:-1], system.state_dim
        self.like = x_next
        M0 = (system.E - self.dt * system.A_sparse).tocsc()
        factorizer = PatternFactorizer("the Newton matrix E - dt (A + J_H)")
        Y = _columns(x_next.reshape(-1, n))
        K = system.kron.values(Y)
        self.factors = [factorizer(newton_matrix(M0, system.kron, self.dt, K[:, b]))
                        for b in range(Y.shape[1])]
        self.E = system.E.tocsr()
        self.G = self.dt * to_numpy(system.B.detach()).astype(np.float64)

    def _rows(self, v: Tensor, width: int) -> np.ndarray:
        return to_numpy(v.detach().expand(*self.lead, width).reshape(-1, width)).astype(
            np.float64)

    def _back(self, rows: list[np.ndarray]) -> Tensor:
        out = np.stack(rows) if rows else np.zeros((0, self.system.state_dim))
        return torch.from_numpy(out).to(self.like).reshape(*self.lead, -1)

    def apply_A(self, v: Tensor) -> Tensor:
        """A_k v (..., n) for v (..., n) with the steps' leading dims."""
        V = self._rows(v, self.system.state_dim)
        return self._back([f.solve(self.E @ r) for f, r in zip(self.factors, V, strict=True)])

    def apply_B(self, w: Tensor) -> Tensor:
        """B_k w (..., n) for w (..., m)."""
        Wm = self._rows(w, self.system.control_dim)
        return self._back([f.solve(self.G @ r) for f, r in zip(self.factors, Wm, strict=True)])

    def apply_A_transpose(self, v: Tensor) -> Tensor:
        """A_kᵀ v = Eᵀ M_k⁻ᵀ v (..., n)."""
        V = self._rows(v, self.system.state_dim)
        return self._back([self.E.T @ f.solve(r, "T")
                           for f, r in zip(self.factors, V, strict=True)])

    def apply_B_transpose(self, v: Tensor) -> Tensor:
        """B_kᵀ v = (dt B)ᵀ M_k⁻ᵀ v (..., m)."""
        V = self._rows(v, self.system.state_dim)
        return self._back([self.G.T @ f.solve(r, "T")
                           for f, r in zip(self.factors, V, strict=True)])

    def dense(self) -> tuple[Tensor, Tensor]:
        """(A (..., n, n), B (..., n, m)): one LU solve of [E | dt B] per step; small n only."""
        n = self.system.state_dim
        _check_dense_size(n, "dense backward-Euler Jacobians")
        rhs = np.hstack([self.E.toarray(), self.G])
        AB = np.stack([f.solve(rhs) for f in self.factors]) if self.factors else np.zeros(
            (0, n, rhs.shape[1]))
        AB = torch.from_numpy(AB).to(self.like).reshape(*self.lead, n, rhs.shape[1])
        return AB[..., :n], AB[..., n:]
