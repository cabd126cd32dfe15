"""LR-ADI for large sparse Lyapunov equations F X Gᵀ + G X Fᵀ + H Hᵀ = 0 (residual-factor
form, projection shifts; module docstring of ``low_rank``).  Returns real factors Z, X ≈ Z Zᵀ."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from torch_ilqr._internal.validation import check_positive, warn_at_caller
from torch_ilqr.reduction.factors import (
    LowRankFactor,
    _columns,
    _compress_blocks,
    _count,
    _gram_norm,
    _rows,
    pencil,
)
from torch_ilqr.reduction.projection import ReductionWarning
from torch_ilqr.reduction.shifted_solves import (
    SpectralProjector,
    _deflation,
    _real_block,
    _ritz_shifts,
    _ShiftedSolver,
)

# --- LR-ADI ---------------------------------------------------------------------------------


def lyapunov_lr_adi(
    A, B, *, E=None, transpose: bool = False, tol: float = 1e-10, max_iter: int = 300,
    shifts="projection", deflation=None, compress_tol: float | None = 1e-8,
) -> LowRankFactor:
    """Low-rank factor of the solution of ``A X E^T + E X A^T + B B^T = 0`` by LR-ADI.

    ``transpose=True`` solves ``A^T X E + E^T X A + B B^T = 0`` (pass ``C^T`` as B for the
    observability Gramian).

    Parameters
    ----------
    A, E : (n, n) scipy.sparse or dense; the pencil must be stable (or deflated). E None = I.
    B : (n, m) dense right-hand-side factor.
    tol : stop when ``||W_k^T W_k||_2 / ||B^T B||_2 <= tol`` (W_k the residual factor).
    max_iter : largest number of shifted solves; on reaching it a ReductionWarning is issued and
        the factor returned with ``converged=False``.
    shifts : "projection" (module docstring) or an array of shifts with Re < 0, cycled; a
        complex p stands for the pair (p, conj p), one real double step (entries with Im < 0
        are ignored).
    deflation : optional (Vm, Wm), (n, k) right/left eigenvector bases of eigenvalues of (A, E)
        to be taken out (marginal ones, as the Burgers mean mode). Then the stable part is solved:
        B is replaced by ``Pi_l B`` and each ADI block projected by ``Pi_r`` (see
        ``SpectralProjector``), so ``Z`` spans a subspace with ``Wm^T E Z = 0`` (for
        ``transpose=True``: ``Vm^T E^T Z = 0``). A is never shifted.
    compress_tol : relative singular-value cut-off of the final ``compress_columns`` (None: off).

    Returns
    -------
    LowRankFactor with Z (n, k) real.
    """
    F, G = pencil(A, E, False)
    run = _AdiRun.start(F, G, _columns(B, "B", F.shape[0]), transpose, deflation)
    return _adi(F, G, [run], tol, max_iter, shifts, compress_tol)[0]


def gramian_factors_lr_adi(
    A, B, C, *, E=None, tol: float = 1e-10, max_iter: int = 300, shifts="projection",
    deflation=None, compress_tol: float | None = 1e-8,
) -> tuple[LowRankFactor, LowRankFactor]:
    """Both Gramian factors of ``E x' = A x + B u, y = C x`` by LR-ADI with shared shifts.

    ``A P E^T + E P A^T + B B^T = 0`` and ``A^T Q E + E^T Q A + C^T C = 0`` run in lockstep:
    one factorization of ``A + p E`` per shift serves both (the second solves with its
    transpose), which halves the factorizations, the dominant cost for large n with a sparse
    LU. Projection shifts come from the latest blocks of both. B (n, m), C (p, n); the other
    parameters as in ``lyapunov_lr_adi`` (``deflation`` = (Vm, Wm) of (A, E), used for both).
    Each factor stops at its own tolerance.

    Returns
    -------
    (controllability factor, observability factor), LowRankFactors.
    """
    F, G = pencil(A, E, False)
    n = F.shape[0]
    runs = [_AdiRun.start(F, G, _columns(B, "B", n), False, deflation),
            _AdiRun.start(F, G, _rows(C, "C", n).T, True, deflation)]
    return tuple(_adi(F, G, runs, tol, max_iter, shifts, compress_tol))


@dataclass
class _AdiRun:
    """State of one LR-ADI iteration on the pencil (F, G), or its transpose."""

    G: object  # G or G^T: the pencil's own G
    transpose: bool
    projector: SpectralProjector | None
    W: np.ndarray
    rhs_norm: float
    blocks: list = field(default_factory=list)
    norms: list = field(default_factory=list)
    shifts: list = field(default_factory=list)
    converged: bool = False

    @classmethod
    def start(cls, F, G, H, transpose, deflation) -> _AdiRun:
        Fo, Go = (F.T.tocsc(), G.T.tocsc()) if transpose else (F, G)
        projector = _deflation(deflation, Fo, Go, transpose)
        if projector is not None:
            H = projector.left(H)
        rhs_norm = _gram_norm(H)
        return cls(Go, transpose, projector, H.copy(), rhs_norm, converged=rhs_norm == 0.0)

    def start_basis(self) -> np.ndarray:
        return self.W if self.projector is None else self.projector.right(self.W)

    def step(self, solve, p: complex, tol: float) -> np.ndarray:
        """One (double) step with shift p; returns the solve V the shifts learn from."""
        V = solve(p, self.W, self.transpose)
        if self.projector is not None:
            V = self.projector.right(V)
        block, self.W = _adi_step(p, V, self.W, self.G)
        self.blocks.append(block)
        self.shifts.append(p)
        self.norms.append(_gram_norm(self.W) / self.rhs_norm)
        self.converged = self.norms[-1] <= tol
        return V

    def result(self, compress_tol) -> LowRankFactor:
        Z = _assemble(self.blocks, compress_tol) if self.blocks else np.zeros((self.W.shape[0], 0))
        return LowRankFactor(
            Z, np.array(self.norms), len(self.shifts), np.array(self.shifts, complex),
            self.converged,
        )


def _adi(F, G, runs, tol, max_iter, shifts, compress_tol) -> list[LowRankFactor]:
    """Step every unconverged run with the shared shift schedule; factors in the same order."""
    tol = check_positive(tol, "tol")
    max_iter = _count(max_iter, "max_iter")
    active = [run for run in runs if not run.converged]
    if active:
        start = np.hstack([run.start_basis() for run in active])
        schedule = _ShiftSchedule(F, G, shifts, start)
        solve = _ShiftedSolver(F, G)
    steps = 0
    while active and steps < max_iter:
        p = schedule.next()
        schedule.observe([run.step(solve, p, tol) for run in active])
        active = [run for run in active if not run.converged]
        steps += 1
    for run in active:
        warn_at_caller(
            f"LR-ADI did not reach tol={tol:g} in {max_iter} steps (residual "
            f"{run.norms[-1]:.3g}); is the pencil stable, or are its marginal eigenvalues "
            "deflated?",
            ReductionWarning)
    return [run.result(compress_tol) for run in runs]


def _assemble(blocks: list, compress_tol: float | None) -> np.ndarray:
    """The factor from its blocks (emptying the list to free them), compressed."""
    Z = np.hstack(blocks) if compress_tol is None else _compress_blocks(blocks, compress_tol)
    blocks.clear()
    return Z


def _adi_step(p: complex, V: np.ndarray, W: np.ndarray, G) -> tuple[np.ndarray, np.ndarray]:
    """One real step (p real) or the real double step of a pair (p, conj p): (Z block, new W)."""
    if p.imag == 0:
        V = V.real
        return np.sqrt(-2.0 * p.real) * V, W - 2.0 * p.real * np.asarray(G @ V)
    gamma, delta = 2.0 * np.sqrt(-p.real), p.real / p.imag
    Vr = V.real + delta * V.imag
    block = np.hstack([gamma * Vr, gamma * np.sqrt(delta**2 + 1.0) * V.imag])
    return block, W - 4.0 * p.real * np.asarray(G @ Vr)


class _ShiftSchedule:
    """Projection shifts, recomputed from the latest block when a batch is used up (the last
    batch is reused when the new one holds no stable value), or a cycled user array."""

    def __init__(self, F, G, shifts, start: np.ndarray):
        self.F, self.G, self.latest = F, G, None
        self.adaptive = isinstance(shifts, str)
        if self.adaptive:
            if shifts != "projection":
                raise ValueError(f"shifts must be 'projection' or an array, got {shifts!r}")
            self.batch = _ritz_shifts(F, G, start)
            if not self.batch.size:
                raise ValueError(
                    "no stable Ritz value of (A, E) on span(B) to start LR-ADI: is the pencil "
                    "stable, or are its marginal eigenvalues deflated?"
                )
        else:
            arr = np.atleast_1d(np.asarray(shifts, dtype=complex))
            if arr.ndim != 1 or arr.size == 0 or not (arr.real < 0).all():
                raise ValueError("shifts must be 'projection' or a 1-D array with all Re < 0")
            self.batch = arr[arr.imag >= 0]  # a pair (p, conj p) is one double step
        self.queue = list(self.batch)

    def next(self) -> complex:
        if not self.queue:
            if self.adaptive:
                latest = np.hstack([_real_block(V) for V in self.latest])
                fresh = _ritz_shifts(self.F, self.G, latest)
                self.batch = fresh if fresh.size else self.batch
            self.queue = list(self.batch)
        return complex(self.queue.pop(0))

    def observe(self, blocks: list) -> None:
        """The latest solves V (made real and stacked only when a new batch needs them)."""
        self.latest = blocks


def lyapunov_residual_norm(A, E, Z, B, *, transpose: bool = False) -> float:
    """``||A Z Z^T E^T + E Z Z^T A^T + B B^T||_2 / ||B^T B||_2`` without n x n matrices.

    ``transpose=True``: the residual of ``A^T X E + E^T X A + B B^T``. Z (n, k), B (n, m).
    The residual is ``U M U^T`` with ``U = [F Z, G Z, B]``; with ``U = Q T`` its 2-norm is that
    of the small ``T M T^T`` (O(n (2k + m)^2)).
    """
    F, G = pencil(A, E, transpose)
    n = F.shape[0]
    Z, H = _columns(Z, "Z", n), _columns(B, "B", n)
    k, m = Z.shape[1], H.shape[1]
    U = np.hstack([np.asarray(F @ Z), np.asarray(G @ Z), H])
    M = np.zeros((2 * k + m,) * 2)
    M[:k, k:2 * k] = M[k:2 * k, :k] = np.eye(k)
    M[2 * k:, 2 * k:] = np.eye(m)
    return _small_norm(U, M) / _gram_norm(H)


def _small_norm(U: np.ndarray, M: np.ndarray) -> float:
    """||U M U^T||_2 for U (n, j), symmetric M (j, j)."""
    T = np.linalg.qr(U, mode="r")
    return float(np.abs(np.linalg.eigvalsh(T @ M @ T.T)).max())
