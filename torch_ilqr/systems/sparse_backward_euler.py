"""Backward-Euler steps of a general sparse quadratic descriptor model (``SparseQuadraticSystem``)
E ẋ = A x + H (x ⊗ x) + B u: the Newton-type iterations and the step's Jacobians.

One step solves R(y) = (E − dt A) y − dt q(y) − (E x + dt B u) = 0, q(y) = H (y ⊗ y), with
Newton matrices M(y) = E − dt (A + J_q(y)), all on one fixed sparsity pattern
(``NewtonPattern``).  Direct solver (``BACKENDS``): SciPy's SuperLU, with the fill-reducing
column order of the first factorization reused by every later one (the default), or, with
the optional ``pypardiso`` (``pip install 'torch-ilqr[pardiso]'``, backend="pardiso"), MKL
Pardiso with its symbolic analysis done once per member and numeric refactorization only.
Modes (``MODES``):
  "newton": one factorization of M(y) per iteration and member (quadratic convergence);
  "simplified": one LU of M₀ = E − dt A per dt, reused by every step and member (chord
      iteration at rate ~‖M₀⁻¹ dt J_q‖, poor when convection dominates); a member whose
      increments stop contracting restarts with full Newton;
  "chord": one LU of M(y₀) at a step's starting guess y₀ (the extrapolation through the last
      states), reused over the following steps and refreshed by Hairer & Wanner's rule
      (§IV.8): after a step whose contraction rate θ exceeded THETA_REFRESH, or at once when
      a step does not converge (then the step is retried with M(y₀), and finally with full
      Newton); the first iteration of a step may already stop on the previous step's rate,
      η = max(θ/(1 − θ), eps)^0.8 (RADAU5's rule).  M(y₀) rather than M(x_k): on the 2-D
      Burgers benchmark (n = 10⁴) θ was 0.01–0.03 with M(y₀) against 0.10–0.16 with M(x_k);
  "newton_krylov": Newton with GMRES on the exact M(y), preconditioned by the chord factor
      (refreshed after a step where GMRES took more than KRYLOV_REFRESH_ITERATIONS).
Every mode tests convergence on the exact residual's increments, so all converge to the same
solution within the Newton tolerance.  DEFAULT_MODE is "chord" (measured in docs/pde2d.md,
"Scale"): on the 2-D Burgers benchmark it factored about every other step where "newton"
factors ~3 times per step, 2.7× faster at n = 10⁴ and ~1.4× per step at n = 10⁵.
"""

from __future__ import annotations

import importlib.util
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

MODES = ("simplified", "newton", "chord", "newton_krylov")
DEFAULT_MODE = "chord"
BACKENDS = ("superlu", "pardiso")
DEFAULT_BACKEND = "superlu"
# refresh the chord factor after a step contracting slower than this: RADAU5's value for
# expensive Jacobians (its default 0.001 is for cheap ones); one refactorization at n = 10⁵
# costs as much as ~35 SuperLU solves (or ~6 Pardiso solves)
THETA_REFRESH = 0.1
KRYLOV_RTOL = 1e-6  # GMRES's relative residual per Newton iteration ("newton_krylov")
KRYLOV_RESTART = 20
# refresh the preconditioner after a step whose GMRES needed more iterations than this
KRYLOV_REFRESH_ITERATIONS = 5

# polynomial extrapolation from x_k, x_{k-1}, ..., x_{k-d} to x_{k+1}, by degree d
_EXTRAPOLATION = {1: (2.0, -1.0), 2: (3.0, -3.0, 1.0), 3: (4.0, -6.0, 4.0, -1.0)}


def pardiso_available() -> bool:
    """True when the optional ``pypardiso`` (MKL Pardiso) is importable."""
    return importlib.util.find_spec("pypardiso") is not None


def default_backend() -> str:
    """DEFAULT_BACKEND: SuperLU (pure SciPy).  Pardiso refactors ~10× faster at n = 10⁵ but
    its solves were not faster, and the chord mode's cost is mostly solves (docs/pde2d.md)."""
    return DEFAULT_BACKEND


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

    def __call__(self, M, slot: int = 0) -> PatternFactor:
        """The factor of a sparse (n, n) M; ValueError naming M when it is singular.  ``slot``
        (the member a factor belongs to) only matters to ``PardisoFactorizer``."""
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


class PardisoFactor:
    """The current numeric factor held by one Pardiso handle; refuses to solve once the handle
    has been refactored (``PardisoFactorizer``)."""

    def __init__(self, handle, M: scipy.sparse.csr_matrix, generation: int):
        self.handle, self.M, self.generation = handle, M, generation

    def solve(self, b: np.ndarray, trans: str = "N") -> np.ndarray:
        """M⁻¹ b or, with trans="T", M⁻ᵀ b, for b (n,) or (n, k)."""
        if self.handle.generation != self.generation:
            raise RuntimeError("this Pardiso factor was overwritten by a later factorization")
        solver = self.handle.solver
        solver.set_iparm(12, 2 if trans == "T" else 0)  # CSR input: 0 solves M, 2 Mᵀ
        solver.set_phase(33)
        return solver._call_pardiso(self.M, np.asfortranarray(b, dtype=np.float64))


class _PardisoHandle:
    def __init__(self, solver):
        self.solver, self.generation, self.analysed = solver, 0, False


class PardisoFactorizer:
    """MKL Pardiso factorizations (optional ``pypardiso``) of matrices on one fixed CSR
    pattern: one handle per ``slot`` (member), analysed (ordering, symbolic factorization)
    once, then numeric refactorization only; a slot holds one factor at a time."""

    def __init__(self, name: str):
        self.name, self.factorizations, self.handles = name, 0, {}

    def __call__(self, M, slot: int = 0) -> PardisoFactor:
        import pypardiso

        M = scipy.sparse.csr_matrix(M)
        handle = self.handles.get(slot)
        if handle is None:
            solver = pypardiso.PyPardisoSolver(mtype=11)  # real non-symmetric
            handle = self.handles[slot] = _PardisoHandle(solver)
        phases = (22,) if handle.analysed else (11, 22)
        try:
            for phase in phases:
                handle.solver.set_phase(phase)
                handle.solver._call_pardiso(M, np.zeros(M.shape[0]))
        except pypardiso.pardiso_wrapper.PyPardisoError as exc:
            handle.analysed = False
            raise ValueError(f"{self.name} could not be factored (Pardiso: {exc})") from exc
        handle.analysed = True
        handle.generation += 1
        self.factorizations += 1
        return PardisoFactor(handle, M, handle.generation)


def make_factorizer(backend: str, name: str):
    """A SuperLU (``PatternFactorizer``) or Pardiso (``PardisoFactorizer``) factorizer."""
    if backend == "superlu":
        return PatternFactorizer(name)
    if backend == "pardiso":
        if not pardiso_available():
            raise ImportError("backend='pardiso' needs the optional pypardiso: "
                              "pip install 'torch-ilqr[pardiso]'")
        return PardisoFactorizer(name)
    raise ValueError(f"backend must be 'auto' or one of {BACKENDS}, got {backend!r}")


class NewtonPattern:
    """M(y) = M₀ − 2 dt K(y) = E − dt (A + J_q(y)) on the fixed CSR pattern of M₀ ∪ P (no entry
    dropped when values cancel, as a reused symbolic factorization needs)."""

    def __init__(self, M0, kron, dt: float):
        M0 = scipy.sparse.csr_matrix(M0)
        M0.sum_duplicates()
        ones = scipy.sparse.csr_matrix((np.ones(kron.size), kron.indices, kron.indptr),
                                       M0.shape)
        union = (abs(M0) + ones).tocsr()
        union.sum_duplicates()
        union.sort_indices()
        self.indptr, self.indices, self.shape = union.indptr, union.indices, M0.shape
        self.kron, self.dt = kron, float(dt)
        keys = np.repeat(np.arange(M0.shape[0]), np.diff(self.indptr)).astype(np.int64) \
            * M0.shape[1] + self.indices
        m0_rows = np.repeat(np.arange(M0.shape[0]), np.diff(M0.indptr)).astype(np.int64)
        self.m0_data = np.zeros(self.indices.size)
        self.m0_data[np.searchsorted(keys, m0_rows * M0.shape[1] + M0.indices)] = M0.data
        p_keys = kron.rows.astype(np.int64) * M0.shape[1] + kron.indices
        self.p_positions = np.searchsorted(keys, p_keys)

    def matrix(self, K_values: np.ndarray) -> scipy.sparse.csr_matrix:
        """M(y) (CSR) from K(y)'s values (|P|,)."""
        data = self.m0_data.copy()
        data[self.p_positions] -= (2.0 * self.dt) * K_values
        return scipy.sparse.csr_matrix((data, self.indices, self.indptr), self.shape)


def newton_matrix(M0, kron, dt: float, K_values: np.ndarray) -> scipy.sparse.csc_matrix:
    """M(y) = M₀ − 2 dt K(y) = E − dt (A + J_q(y)) (CSC) from K(y)'s values (|P|,)."""
    return (M0 - (2.0 * dt) * kron.matrix(K_values)).tocsc()


class SparseBackwardEulerNewton:
    """Newton-type iterations for backward-Euler steps of a ``SparseQuadraticSystem`` (module
    docstring), batched over members; built by ``system.backward_euler_newton(dt, batch)``.

    Holds M₀ = E − dt A (CSC) and its LU (``simplified``, and the rounding floor), the Newton
    matrices' pattern and factorizer (``backend``: "auto" = DEFAULT_BACKEND, or "pardiso"
    where pypardiso is installed), and the chord factors per member.  ``factorizations`` and
    ``solves`` (right-hand sides through a factor, GMRES's preconditioner applications
    included) count work.
    """

    def __init__(self, system: SparseQuadraticSystem, dt: float, mode: str = "auto",
                 backend: str = "auto"):
        mode = DEFAULT_MODE if mode == "auto" else mode
        if mode not in MODES:
            raise ValueError(f"mode must be 'auto' or one of {MODES}, got {mode!r}")
        backend = default_backend() if backend == "auto" else backend
        self.system, self.dt, self.mode = system, float(dt), mode
        self.E = system.E.tocsc()
        self.M0 = (self.E - self.dt * system.A_sparse).tocsc()
        self.pattern = NewtonPattern(self.M0, system.kron, self.dt)
        self.factor = make_factorizer(backend, "the Newton matrix E - dt (A + J_H)")
        self.backend = backend
        self._lu0 = None
        self._inv_norm = None
        self.Bd = to_numpy(system.B.detach()).astype(np.float64)
        self.norms = (scipy.sparse.linalg.norm(self.E, np.inf),
                      self.dt * scipy.sparse.linalg.norm(system.A_sparse, np.inf),
                      self.dt * float(system.kron.abs_row_sum.max(initial=0.0)))
        self.solves = 0
        self._chord: list = []  # per member: its chord factor, or None (factor at next step)
        self._eta = np.zeros(0)  # per member: θ/(1 − θ) of its factor's last measured rate
        self._krylov_its, self._krylov_slow = np.zeros(0, int), np.zeros(0, bool)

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

    # -- increments, one function per mode: (R (n, k), K (|P|, k), members (k,)) -> δ ------
    def _simplified_increments(self, R, K, members):
        self.solves += R.shape[1]
        return self.lu0().solve(R)

    def _newton_increments(self, R, K, members):
        self.solves += R.shape[1]
        D = np.empty_like(R)
        for c, b in enumerate(members):
            D[:, c] = self.factor(self.pattern.matrix(K[:, c]), slot=int(b)).solve(R[:, c])
        return D

    def _chord_increments(self, R, K, members):
        self.solves += R.shape[1]
        D = np.empty_like(R)
        for c, b in enumerate(members):
            D[:, c] = self._chord[b].solve(R[:, c])
        return D

    def _krylov_increments(self, R, K, members):
        """GMRES on M(y) δ = R to KRYLOV_RTOL, preconditioned by the member's chord factor;
        a member whose GMRES fails gets a NaN increment (and stops)."""
        n = R.shape[0]
        D = np.empty_like(R)
        for c, b in enumerate(members):
            lu = self._chord[b]

            def precondition(v, lu=lu, b=b):
                self.solves += 1
                self._krylov_its[b] += 1
                return lu.solve(np.asarray(v, float).ravel())

            Minv = scipy.sparse.linalg.LinearOperator((n, n), matvec=precondition,
                                                      dtype=np.float64)
            self._krylov_its[b] = 0
            d, info = scipy.sparse.linalg.gmres(
                self.pattern.matrix(K[:, c]), R[:, c], M=Minv, rtol=KRYLOV_RTOL, atol=0.0,
                restart=KRYLOV_RESTART, maxiter=5)
            D[:, c] = d if info == 0 else np.nan
            self._krylov_slow[b] |= self._krylov_its[b] > KRYLOV_REFRESH_ITERATIONS
        return D

    def _iterate(self, Y, C0, tol, max_iter: int, increments, members, stop_on_stall: bool,
                 eta0: np.ndarray | None = None):
        """Iterate the members (columns of Y, in place; ``members`` their indices in the batch)
        until their increments are small: max|δ| <= tol or θ/(1 − θ) max|δ| <= tol,
        θ = max|δ| / max|δ_prev| < 1 (the remaining error's estimate, Hairer & Wanner §IV.8);
        in the first iteration η max|δ| <= tol with η = eta0 (a rate carried over from the
        previous step) where given.  A non-finite member stops; with ``stop_on_stall`` so does
        one with θ >= 1.  Returns (converged (k,), iterations, last θ (k,), NaN if none)."""
        b = Y.shape[1]
        active, done = np.ones(b, bool), np.zeros(b, bool)
        prev = np.full(b, np.inf)
        last_theta = np.full(b, np.nan)
        its = 0
        for _ in range(max_iter):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            its += 1
            R, K = self.residual(Y[:, idx], C0[:, idx])
            D = increments(R, K, members[idx])
            Y[:, idx] -= D
            dmax = np.abs(D).max(axis=0)
            first = ~np.isfinite(prev[idx])
            with np.errstate(invalid="ignore", divide="ignore"):
                theta = np.where(first, np.nan, dmax / prev[idx])
                estimate = np.where(theta < 1, theta / (1 - theta) * dmax, np.inf)
                if eta0 is not None:
                    estimate = np.where(first, eta0[idx] * dmax, estimate)
            last_theta[idx[~first]] = theta[~first]
            finite = np.isfinite(dmax) & np.isfinite(Y[:, idx]).all(axis=0)
            conv = finite & ((dmax <= tol[idx]) | (estimate <= tol[idx]))
            stalled = ~first & (theta >= 1) if stop_on_stall else False
            stop = conv | ~finite | stalled
            done[idx[conv]] = True
            active[idx[stop]] = False
            prev[idx] = dmax
        return done, its, last_theta

    # -- chord bookkeeping -----------------------------------------------------------------
    def _refresh_chord(self, Y0: np.ndarray, members: np.ndarray) -> None:
        """Factor M(y₀) at the step's starting guesses Y0[:, members] for those members."""
        if members.size == 0:
            return
        K = self.system.kron.values(Y0[:, members])
        for c, b in enumerate(members):
            self._chord[b] = None  # a Pardiso slot is overwritten: drop the old factor first
            self._chord[b] = self.factor(self.pattern.matrix(K[:, c]), slot=int(b))
        self._eta[members] = np.inf

    def _solve_chord(self, X, Y0, C0, tol, max_iter: int, krylov: bool):
        """The "chord" / "newton_krylov" iteration on all members (module docstring):
        returns (Y, converged (b,), iterations)."""
        b = X.shape[1]
        if len(self._chord) != b:  # a new batch size: new members, new factors
            self._chord, self._eta = [None] * b, np.full(b, np.inf)
        self._krylov_its, self._krylov_slow = np.zeros(b, int), np.zeros(b, bool)
        members = np.arange(b)
        fresh = np.array([f is None for f in self._chord])
        self._refresh_chord(Y0, np.flatnonzero(fresh))
        increments = self._krylov_increments if krylov else self._chord_increments
        eta0 = None if krylov else np.where(
            np.isfinite(self._eta), np.maximum(self._eta, np.finfo(float).eps) ** 0.8, np.inf)
        Y = Y0.copy()
        done, its, theta = self._iterate(Y, C0, tol, max_iter, increments, members, True, eta0)
        retry = np.flatnonzero(~done & ~fresh)  # stale factor failed: refactor at y₀, retry
        if retry.size:
            self._refresh_chord(Y0, retry)
            Yr = Y0[:, retry].copy()
            done_r, its_r, theta_r = self._iterate(Yr, C0[:, retry], tol[retry], max_iter,
                                                   increments, retry, True)
            Y[:, retry], done[retry], theta[retry] = Yr, done_r, theta_r
            its += its_r
        measured = np.isfinite(theta)
        with np.errstate(divide="ignore"):
            self._eta[measured] = np.where(theta[measured] < 1,
                                           theta[measured] / (1 - theta[measured]), np.inf)
        degraded = self._krylov_slow if krylov else measured & (theta > THETA_REFRESH)
        for j in np.flatnonzero(degraded):
            self._chord[j] = None  # Hairer–Wanner: a new Jacobian for the next step
        return Y, done, its

    def solve(self, x: Tensor, u: Tensor, guess: Tensor | None, newton_tol: float,
              max_iter: int, out: Tensor | None = None,
              previous: tuple[Tensor, ...] = ()) -> tuple[Tensor, int]:
        """y (b, n) with R(y) = 0 from x (b, n), u (b, m) and the iterations run; y written to
        ``out`` when given.  Starts from ``guess``, or the polynomial extrapolation through x
        and ``previous`` (1–3 earlier states, newest first), or x.  Tolerance ``tolerance``
        (floored at the dtype's rounding level).  A member that does not converge in
        ``max_iter`` iterations (every mode, after its fallbacks) gets NaN."""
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
        members = np.arange(X.shape[1])
        if self.mode in ("chord", "newton_krylov"):
            Y, done, its = self._solve_chord(X, Y0, C0, tol, max_iter,
                                             self.mode == "newton_krylov")
        else:
            Y = Y0.copy()
            simplified = self.mode == "simplified"
            increments = self._simplified_increments if simplified else self._newton_increments
            done, its, _ = self._iterate(Y, C0, tol, max_iter, increments, members, simplified)
        if self.mode != "newton" and not done.all():  # the last resort: full Newton
            redo = np.flatnonzero(~done)
            Yr = Y0[:, redo].copy()
            if self.mode != "simplified":
                self._chord_drop(redo)
            done_r, its_r, _ = self._iterate(Yr, C0[:, redo], tol[redo], max_iter,
                                             self._newton_increments, redo, False)
            Y[:, redo], done[redo] = Yr, done_r
            its += its_r
        Y[:, ~done] = np.nan
        y = torch.from_numpy(np.ascontiguousarray(Y.T)).to(x)
        if out is not None:
            out.copy_(y)
            return out, its
        return y, its

    def _chord_drop(self, members: np.ndarray) -> None:
        """Forget the chord factors of ``members`` (their Pardiso slots are about to be reused
        by full Newton); they are factored again at the next step."""
        for b in members:
            self._chord[b] = None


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
