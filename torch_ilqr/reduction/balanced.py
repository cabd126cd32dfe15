"""Balanced truncation (thesis Algorithm 2) and LQG balanced truncation (Algorithm 3).

Shapes: A (n, n), B (n, m), C (p, n); a Projection holds V, W (n, r).

Both run one skeleton, ``_balance`` (as pymor's ``GenericBTReductor``), and differ only in
the Gramian strategy (Lyapunov vs. Riccati) and the error bound (``Projection.kind``).
The square-root method: ``P = Rc Rc^T``, ``Q = Lo Lo^T``, ``Lo^T Rc = U S Y^T``,
``V = Rc Y_r S_r^(-1/2)``, ``W = Lo U_r S_r^(-1/2)``; the n x n balancing transformation is
never formed. (Lines 9-10 of Algorithms 2 and 3 as printed, ``T = R[:, 1:l] V[:, 1:l]
Sigma[:, 1:l]^(-1/2)``, do not conform: all columns of the Gramian factor are needed, and only
the l x l leading block of Sigma; "T^-1" there is the (l, n) left inverse ``W^T``.)

Gramian factors come from rank-revealing symmetric eigendecompositions (``psd_factor``), so
semidefinite Gramians work; the order is capped at the numerical rank, with a warning.

Marginal and unstable modes (plain BT only). With Re(lambda) >= -stability_tol * ||A||_1 the
Lyapunov equations are singular (the Burgers model's mean mode has lambda = 0 exactly) or have
no PSD solution. We split A by an ordered real Schur form and a Sylvester equation into a
marginal/unstable block and a stable block, keep the former EXACTLY (the first ``num_exact``
columns of V and W; their singular values reported as ``inf``), and balance the stable block
with its own, finite Hankel singular values; the BT bound then holds for the stable tail. We do
not shift A to A - alpha I: that reduces a different system, whose singular values (and ROM)
depend on the arbitrary alpha and whose bound says nothing about the original error; the
marginal mode would be replaced by a slow decay. LQG-BT needs none of this: its Riccati
solutions exist for stabilizable and detectable systems, marginal or unstable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse

from torch_ilqr._internal.validation import check_positive, warn_at_caller
from torch_ilqr.reduction._checks import (
    as_matrix,
    check_noise_input,
    check_order,
    check_spd,
    check_system,
)
from torch_ilqr.reduction.gramians import lyapunov_pair, psd_factor, solve_riccati
from torch_ilqr.reduction.large_scale import (
    low_rank_balanced_truncation,
    low_rank_lqg_balanced_truncation,
)
from torch_ilqr.reduction.projection import Projection, ReductionWarning
from torch_ilqr.reduction.square_root import square_root_balance

_EPS = np.finfo(np.float64).eps

# (A, B, C, rtol) -> (Rc, Lo), factors of the two Gramians of a system that is to be balanced.
GramianFactors = Callable[
    [np.ndarray, np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray]
]


@dataclass(frozen=True)
class _Split:
    """``x = Vu xu + Vs xs`` with ``[Wu Ws]^T [Vu Vs] = I`` and both parts A-invariant.

    Vu, Wu (n, k): the modes kept exactly. Vs, Ws (n, n - k), or None for the identity.
    (As, Bs, Cs): the part to be balanced, ``(Ws^T A Vs, Ws^T B, C Vs)``.
    """

    Vu: np.ndarray
    Wu: np.ndarray
    Vs: np.ndarray | None
    Ws: np.ndarray | None
    As: np.ndarray
    Bs: np.ndarray
    Cs: np.ndarray
    eigenvalues: np.ndarray

    @classmethod
    def none(cls, A, B, C) -> _Split:
        empty = np.zeros((A.shape[0], 0))
        return cls(empty, empty, None, None, A, B, C, np.zeros(0, complex))

    def lift(self, right: np.ndarray, left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.Vs is None:
            return right, left
        return self.Vs @ right, self.Ws @ left


def _spectral_split(A, B, C, stability_tol: float) -> _Split:
    """Split off the eigenvalues with Re >= -stability_tol * ||A||_1 (the k "exact" modes).

    ``A Z = Z T`` (ordered real Schur), ``T = [[T11, T12], [0, T22]]``; with
    ``T11 X - X T22 = -T12`` the basis ``[Z1, Z1 X + Z2]`` block-diagonalizes A into
    ``diag(T11, T22)``; its inverse transpose is ``[Z1 - Z2 X^T, Z2]``.
    """
    threshold = -stability_tol * np.linalg.norm(A, 1)
    try:
        T, Z, k = scipy.linalg.schur(A, output="real", sort=lambda re, im: re >= threshold)
    except np.linalg.LinAlgError as exc:  # reordering broke an eigenvalue near the threshold
        raise ValueError(
            f"cannot order the Schur form of A at Re = {threshold:.3g}: {exc}; "
            f"adjust stability_tol={stability_tol:g}"
        ) from exc
    n = A.shape[0]
    T11, T12, T22 = T[:k, :k], T[:k, k:], T[k:, k:]
    X = np.zeros((k, n - k))
    if 0 < k < n:
        X, scale, info = scipy.linalg.lapack.dtrsyl(T11, T22, -T12, isgn=-1)
        X = X / scale
        if info != 0 or not np.isfinite(X).all():
            raise ValueError(
                "cannot separate the marginal/unstable eigenvalues of A from the stable ones "
                f"(Sylvester solve info={info}); adjust stability_tol={stability_tol:g}"
            )
    Z1, Z2 = Z[:, :k], Z[:, k:]
    Vs = Z1 @ X + Z2
    return _Split(
        Vu=Z1, Wu=Z1 - Z2 @ X.T, Vs=Vs, Ws=Z2,
        As=T22, Bs=Z2.T @ B, Cs=C @ Vs, eigenvalues=np.linalg.eigvals(T11),
    )


def _lyapunov_factors(A, B, C, rtol):
    P, Q = lyapunov_pair(A, B @ B.T, C.T @ C)
    return psd_factor(P, rtol), psd_factor(Q, rtol)


def _riccati_factors(R: np.ndarray, G: np.ndarray | None = None) -> GramianFactors:
    """G (n, q): the filter's noise input (None: B)."""
    def factors(A, B, C, rtol):
        N = B if G is None else G
        P = solve_riccati(A.T, C.T @ C, N @ N.T)  # filter: A P + P A^T - P C^T C P + G G^T = 0
        Q = solve_riccati(A, B @ np.linalg.solve(R, B.T), C.T @ C)  # control
        return psd_factor(P, rtol), psd_factor(Q, rtol)

    return factors


def _balance(split: _Split, kind: str, factors: GramianFactors, rank_tol: float | None):
    """The square-root balancing of ``split``'s stable part, at the largest available order."""
    n, k = split.Vu.shape
    rtol = n * _EPS if rank_tol is None else rank_tol
    if k < n:
        Rc, Lo = factors(split.As, split.Bs, split.Cs, rtol)
    else:  # every mode is kept exactly
        Rc = Lo = np.zeros((0, 0))
    V, W, s = square_root_balance(Rc, Lo, rank_tol=rtol, num_exact=k, kind=kind)
    right, left = split.lift(V, W)
    right, left = np.hstack([split.Vu, right]), np.hstack([split.Wu, left])
    sv = np.zeros(n)
    sv[:k] = np.inf
    sv[k:k + s.size] = s
    return Projection(
        right, left, sv, kind, num_exact=k, exact_eigenvalues=split.eigenvalues,
        gramian_ranks=(Rc.shape[1], Lo.shape[1]), _right=right, _left=left,
    )


def _warn_unstable(split: _Split, threshold: float) -> None:
    unstable = split.eigenvalues[split.eigenvalues.real > threshold]
    if unstable.size:
        warn_at_caller(
            f"A has {unstable.size} unstable eigenvalue(s) {np.round(unstable, 6)}; balanced "
            "truncation keeps them exactly in the ROM (singular values reported as inf)",
            ReductionWarning)


def _reduce(kind, A, B, C, order, *, R=None, noise_input=None, stability_tol=1e-8,
            rank_tol=None) -> Projection:
    """Checks, then the strategy of ``kind`` (split, Gramian factors), then ``_balance``.

    Returns the balancing at order ``order``, or at the largest order when it is None.
    """
    A, B, C = check_system(A, B, C)
    order = None if order is None else check_order(order, A.shape[0])
    rank_tol = None if rank_tol is None else check_positive(rank_tol, "rank_tol")
    if kind == "bt":
        stability_tol = check_positive(stability_tol, "stability_tol")
        split = _spectral_split(A, B, C, stability_tol)
        _warn_unstable(split, stability_tol * np.linalg.norm(A, 1))
        factors = _lyapunov_factors
    else:
        G = None if noise_input is None else check_noise_input(noise_input, A.shape[0])
        split = _Split.none(A, B, C)
        factors = _riccati_factors(check_spd(R, "R", B.shape[1]), G)
    full = _balance(split, kind, factors, rank_tol)
    return full if order is None else full.truncate(order)


METHODS = ("auto", "dense", "low_rank")
# "auto" takes the low-rank path for sparse input from this many states on: the measured
# crossover on Burgers (benchmarks/bench_dense_vs_low_rank.py; 2-core VM, one thread): BT
# 0.012 s dense vs 0.021 s low-rank at n = 100, 0.057 vs 0.029 s at n = 200; LQG-BT 0.036 vs
# 0.036 s at n = 100, 0.23 vs 0.039 s at n = 200.
LOW_RANK_MIN_STATES = 200


def _torch_sparse_to_scipy(value):
    """A torch sparse tensor as a scipy COO matrix (other values unchanged)."""
    layout = getattr(value, "layout", None)
    if layout is None or str(layout) == "torch.strided":
        return value
    coo = value.to_sparse_coo().coalesce()
    rows, cols = coo.indices().cpu().numpy()
    return scipy.sparse.coo_matrix((coo.values().cpu().numpy(), (rows, cols)), shape=coo.shape)


def _choose(method: str, A, E) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method != "auto":
        return method
    sparse_input = scipy.sparse.issparse(A) or scipy.sparse.issparse(E)
    return "low_rank" if sparse_input and A.shape[0] >= LOW_RANK_MIN_STATES else "dense"


def _dense_with_mass(kind, A, B, C, order, E, **options) -> Projection:
    """The dense reduction of the explicit system (E⁻¹A, E⁻¹B, C), returned in descriptor form
    (test basis E⁻ᵀW, so that Wᵀ E V = I) with ``E`` set; E None: the plain dense path."""
    A = _densify(A, "A")
    if E is None:
        return _reduce(kind, A, B, C, order, **options)
    A, E = as_matrix(A, "A"), as_matrix(_densify(E, "E"), "E")
    if E.shape != A.shape:
        raise ValueError(f"E must have the shape of A {A.shape}, got {E.shape}")
    try:
        EA, EB = np.linalg.solve(E, A), np.linalg.solve(E, as_matrix(B, "B"))
    except np.linalg.LinAlgError as exc:
        raise ValueError("E must be nonsingular") from exc
    if options.get("noise_input") is not None:  # the filter's input, explicit form E⁻¹G
        G = check_noise_input(options["noise_input"], A.shape[0])
        options = dict(options, noise_input=np.linalg.solve(E, G))
    proj = _reduce(kind, EA, EB, C, order, **options)
    to_descriptor = np.linalg.inv(E).T
    left = None if proj._left is None else to_descriptor @ proj._left
    return Projection(proj.V, to_descriptor @ proj.W, proj.singular_values, proj.kind,
                      proj.num_exact, proj.exact_eigenvalues, proj.gramian_ranks, proj._right,
                      left, E=E)


def _densify(M, name: str):
    """A scipy.sparse matrix as a dense array (the dense path's input); others unchanged."""
    return M.toarray() if scipy.sparse.issparse(M) else M


def _dispatch(kind, A, B, C, order, E, method, dense_options, low_rank_options):
    A, E = _torch_sparse_to_scipy(A), _torch_sparse_to_scipy(E)
    if _choose(method, A, E) == "low_rank":
        fn = low_rank_balanced_truncation if kind == "bt" else low_rank_lqg_balanced_truncation
        options = {k: v for k, v in dense_options.items() if v is not None}
        return fn(A, B, C, order, E=E, **options, **low_rank_options)
    if low_rank_options:
        raise ValueError(f"options {sorted(low_rank_options)} are for method='low_rank' only")
    options = {k: v for k, v in dense_options.items() if v is not None}
    return _dense_with_mass(kind, A, B, C, order, E, **options)


def balanced_truncation(
    A, B, C, order: int, *, E=None, method: str = "auto", stability_tol: float | None = None,
    rank_tol: float | None = None, **low_rank_options,
) -> Projection:
    """Balanced truncation of ``E x' = A x + B u, y = C x`` (thesis Algorithm 2).

    Parameters
    ----------
    A, B, C : array-like or torch tensors, (n, n), (n, m), (p, n); A (and E) may also be
        scipy.sparse matrices or torch sparse tensors.
    order : int
        r, 1 <= r <= n; at least the number of marginal/unstable modes, which are kept exactly.
        Capped at the numerical rank with a ReductionWarning.
    E : (n, n), optional
        Nonsingular mass matrix of a descriptor system (None: the identity).  With E the
        returned bases satisfy ``W.T @ E @ V = I`` and ``Projection.E`` is set.
    method : "auto", "dense" or "low_rank"
        "dense": rank-revealing factors of the dense Gramians (sign iteration, O(n³));
        "low_rank": LR-ADI factors (``low_rank_balanced_truncation``; O(n) per iteration for
        sparse A, E); "auto": low-rank for sparse A or E with n >= LOW_RANK_MIN_STATES, else
        dense.
    stability_tol : float, optional
        Eigenvalues with ``Re(lambda) >= -stability_tol * ||A||_1`` (dense; relative to
        ``||A||_1 / ||E||_1`` for low-rank) count as marginal/unstable and are kept exactly
        (module docstring); unstable ones (Re > +tol) also warn.  Default 1e-8 dense, 1e-12
        low-rank.
    rank_tol : float, optional
        Relative cut-off for Gramian eigenvalues and singular values (default n * eps dense,
        1e-12 low-rank).
    **low_rank_options
        ``tol``, ``max_iter``, ``num_eigs``, ``compress_tol`` of the low-rank solver.

    Returns
    -------
    Projection
        V, W (n, r) with ``W.T @ V = I`` (``W.T @ E @ V = I`` with E); ``kind="bt"``;
        ``singular_values`` the Hankel singular values (inf for exact modes; the low-rank path
        gives only the computed leading ones). ROM: ``(W^T A V, W^T B, C V)``, with
        ``||G - G_r||_Hinf <= projection.error_bound()``.
    """
    return _dispatch("bt", A, B, C, order, E, method,
                     {"stability_tol": stability_tol, "rank_tol": rank_tol}, low_rank_options)


def lqg_balanced_truncation(
    A, B, C, order: int, R=None, *, E=None, method: str = "auto", rank_tol: float | None = None,
    noise_input=None, **low_rank_options,
) -> Projection:
    """LQG balanced truncation of ``E x' = A x + B u, y = C x`` (thesis Algorithm 3).

    Balances the stabilizing solutions of the filter and control Riccati equations
    ``A P + P A^T - P C^T C P + B B^T = 0`` and ``A^T Q + Q A - Q B R^-1 B^T Q + C^T C = 0``
    (with E: ``A P E^T + E P A^T - E P C^T C P E^T + B B^T = 0`` and its dual).
    A may be unstable or marginal; (A, B) must be stabilizable and (A, C) detectable, otherwise
    ValueError.

    Parameters
    ----------
    A, B, C, E, method : as in ``balanced_truncation`` (low-rank: RADI factors,
        ``low_rank_lqg_balanced_truncation``).
    order : int
        r, 1 <= r <= n, capped at the numerical rank with a ReductionWarning.
    R : (m, m) symmetric positive definite, optional
        Input cost weight; identity when None.
    rank_tol : float, optional
        As in ``balanced_truncation``.
    noise_input : (n, q), optional
        G of the filter equation (``... + G G^T = 0`` instead of ``B B^T``), the input matrix
        of the process noise; None: B.  The control equation keeps B and R.  E.g.
        ``initial_state_inputs(B, x0, E=E)`` to balance the initial state as well.
    **low_rank_options
        ``tol``, ``max_iter``, ``stability_tol`` (of the PBH test), ``num_eigs``,
        ``compress_tol`` of the low-rank solver.

    Returns
    -------
    Projection
        ``kind="lqgbt"``; ``singular_values`` the LQG characteristic values
        ``sqrt(eig(P Q))``, descending.
    """
    return _dispatch("lqgbt", A, B, C, order, E, method,
                     {"R": R, "rank_tol": rank_tol, "noise_input": noise_input},
                     low_rank_options)


def hankel_singular_values(A, B, C, *, stability_tol: float = 1e-8) -> np.ndarray:
    """(n,) Hankel singular values of ``(A, B, C)``, descending; inf for marginal/unstable modes."""
    return _reduce("bt", A, B, C, None, stability_tol=stability_tol).singular_values


def lqg_characteristic_values(A, B, C, R=None) -> np.ndarray:
    """(n,) LQG characteristic values ``sqrt(eig(P Q))`` of ``(A, B, C)``, weight R; descending."""
    return _reduce("lqgbt", A, B, C, None, R=R).singular_values
