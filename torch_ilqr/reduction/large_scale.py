"""Balanced truncation and LQG-BT of large sparse descriptor systems from low-rank factors.

``E x' = A x + B u, y = C x`` with A, E (n, n) scipy.sparse (or dense), B (n, m), C (p, n).
The Gramians (or Riccati solutions) come as factors ``P ~ Rc Rc^T``, ``Q ~ Lo Lo^T`` from
``low_rank.lyapunov_lr_adi`` / ``low_rank.riccati_lr_radi``, of the generalized equations

    BT:      A P E^T + E P A^T + B B^T = 0,     A^T Q E + E^T Q A + C^T C = 0
    LQG-BT:  A P E^T + E P A^T - E P C^T C P E^T + B B^T = 0,
             A^T Q E + E^T Q A - E^T Q B R^-1 B^T Q E + C^T C = 0

and the square-root method works on the small ``Lo^T E Rc = U S Y^T``:
``V = Rc Y S^-1/2``, ``W = Lo U S^-1/2``, so that ``W^T E V = I``. The values ``S`` are the
Hankel singular values (LQG characteristic values) of the explicit system
``(E^-1 A, E^-1 B, C)``, as ``eig(P E^T Q E)``; the dense path applied to ``E^-1 A`` gives the
same ones.

Convention: the ROM is ``(W^T A V, W^T B, C V)`` (``Projection.reduce(A, B, C)``); for the
explicit system ``x' = E^-1 A x + E^-1 B u`` use ``Projection.explicit()`` (test basis E^T W).

Marginal and unstable eigenvalues (BT only), as in the dense ``balanced_truncation``: those with
``Re(lambda) >= -stability_tol * ||A||_1 / ||E||_1`` are found by shift-invert Arnoldi near 0
(``marginal_eigenspaces``; O(n) per step), kept exactly (the first ``num_exact`` columns of
V and W, singular values ``inf``), and deflated from both Lyapunov equations by spectral
projection. A is never shifted. Only eigenvalues near 0 are looked for: an unstable eigenvalue
far from 0 (beyond the stable ones nearest 0) is missed and makes LR-ADI fail (ValueError).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from torch_ilqr._internal.validation import check_positive, warn_at_caller
from torch_ilqr.reduction._checks import as_matrix, check_noise_input, check_order, check_spd
from torch_ilqr.reduction.low_rank import (
    as_sparse_square,
    gramian_factors_lr_adi,
    orthonormal_basis,
    riccati_lr_radi,
)
from torch_ilqr.reduction.projection import Projection, ReductionWarning
from torch_ilqr.reduction.square_root import square_root_balance

_DENSE_EIG_BELOW = 100  # below this n, eigenvalues near 0 come from a dense QZ


def check_descriptor_system(A, B, C, E):
    """(A, E) as csc arrays (n, n), B (n, m), C (p, n) float64; E None gives the identity."""
    A = as_sparse_square(A, "A")
    n = A.shape[0]
    E = scipy.sparse.identity(n, format="csc") if E is None else as_sparse_square(E, "E", n)
    B, C = as_matrix(B, "B"), as_matrix(C, "C")
    if B.shape[0] != n or B.shape[1] == 0:
        raise ValueError(f"B must have shape ({n}, m) with m >= 1, got {B.shape}")
    if C.shape[1] != n or C.shape[0] == 0:
        raise ValueError(f"C must have shape (p, {n}) with p >= 1, got {C.shape}")
    return A, B, C, E


def stability_threshold(A, E, stability_tol: float) -> float:
    """``stability_tol * ||A||_1 / ||E||_1``: eigenvalues with Re above minus this are marginal.

    ``||A||_1 / ||E||_1`` is an O(nnz) stand-in for the dense path's ``||E^-1 A||_1`` (equal
    for E = I, and within a small factor for mass matrices).
    """
    return stability_tol * scipy.sparse.linalg.norm(A, 1) / scipy.sparse.linalg.norm(E, 1)


def _shift_invert(A, E, threshold: float):
    """(sigma, LU of A - sigma E) with sigma > 0 just right of the marginal band."""
    sigma = max(threshold, 1e-300)
    for _ in range(8):
        try:
            return sigma, scipy.sparse.linalg.splu((A - sigma * E).tocsc())
        except RuntimeError:  # sigma hit an eigenvalue or A is exactly singular there
            sigma *= 10.0
    raise ValueError("cannot factor A - sigma E for any sigma near 0 (is E singular?)")


def _nearest_eigenpairs(A, E, k: int, threshold: float, left: bool):
    """The k eigenpairs of (A, E) (or of (A^T, E^T) when left) nearest sigma ~ 0."""
    n = A.shape[0]
    sigma, lu = _shift_invert(A, E, threshold)
    trans, Em = ("T", E.T.tocsc()) if left else ("N", E)
    op = scipy.sparse.linalg.LinearOperator(
        (n, n), matvec=lambda x: lu.solve(np.asarray(Em @ x), trans=trans), dtype=np.float64
    )
    mu, vecs = scipy.sparse.linalg.eigs(op, k=k, which="LM", tol=0, maxiter=50 * n)
    return sigma + 1.0 / mu, vecs


def _dense_eigenpairs(A, E, left: bool):
    Ad, Ed = A.toarray(), E.toarray()
    if left:
        Ad, Ed = Ad.T, Ed.T
    lam, vecs = scipy.linalg.eig(Ad, Ed)
    return lam, vecs


def _marginal_pairs(A, E, threshold: float, left: bool, num_eigs: int):
    """Eigenpairs with Re >= -threshold; Arnoldi with k doubled until a stable one shows up."""
    n = A.shape[0]
    if n < _DENSE_EIG_BELOW:
        lam, vecs = _dense_eigenpairs(A, E, left)
    else:
        k = min(num_eigs, n - 2)
        while True:
            lam, vecs = _nearest_eigenpairs(A, E, k, threshold, left)
            if (lam.real < -threshold).any() or k >= n // 2:
                break
            k = min(2 * k, n - 2)
    keep = np.isfinite(lam) & (lam.real >= -threshold)
    return lam[keep], vecs[:, keep]


def _real_basis(vecs: np.ndarray, count: int) -> np.ndarray:
    """Orthonormal real basis (n, count) of the span of complex eigenvectors (closed under
    conjugation)."""
    U, _, _ = np.linalg.svd(np.hstack([vecs.real, vecs.imag]), full_matrices=False)
    return U[:, :count]


def marginal_eigenspaces(A, E, threshold: float, num_eigs: int = 6):
    """Marginal/unstable eigenvalues of (A, E) near 0 and real right/left bases.

    Returns (eigenvalues (k,), Vm (n, k), Wm (n, k)) with ``A Vm = E Vm Lm`` and
    ``Wm^T A = Lm' Wm^T E`` (orthonormal columns). k = 0 gives empty arrays.
    """
    n = A.shape[0]
    lam, right = _marginal_pairs(A, E, threshold, False, num_eigs)
    lam_left, left = _marginal_pairs(A, E, threshold, True, num_eigs)
    if lam.size != lam_left.size:
        raise ValueError(
            f"found {lam.size} marginal/unstable right but {lam_left.size} left eigenvectors of "
            f"(A, E) (threshold Re >= {-threshold:.3g}); adjust stability_tol"
        )
    if lam.size == 0:
        return lam, np.zeros((n, 0)), np.zeros((n, 0))
    return lam, _real_basis(right, lam.size), _real_basis(left, lam.size)


def _warn_unstable(eigenvalues: np.ndarray, threshold: float) -> None:
    unstable = eigenvalues[eigenvalues.real > threshold]
    if unstable.size:
        warn_at_caller(
            f"A has {unstable.size} unstable eigenvalue(s) {np.round(unstable, 6)}; balanced "
            "truncation keeps them exactly in the ROM (singular values reported as inf)",
            ReductionWarning)


def _converged(factor, what: str):
    if not factor.converged:
        raise ValueError(
            f"LR-ADI for the {what} Gramian did not converge (relative residual "
            f"{factor.residual_norms[-1]:.3g}); unstable eigenvalues far from 0, or max_iter "
            "too small?"
        )
    return factor.Z


def _solver_info(first, second) -> dict:
    return dict(
        iterations=(first.iterations, second.iterations),
        residuals=(float(first.residual_norms[-1]) if first.iterations else 0.0,
                   float(second.residual_norms[-1]) if second.iterations else 0.0),
    )


def _square_root(Rc, Lo, E, exact_V, exact_W, kind, rank_tol, eigenvalues, info):
    """Projection from the factors; the exact block first (``exact_W^T E exact_V = I``)."""
    k = exact_V.shape[1]
    V, W, s = square_root_balance(Rc, Lo, rank_tol=rank_tol, num_exact=k, kind=kind, E=E)
    right, left = np.hstack([exact_V, V]), np.hstack([exact_W, W])
    sv = np.concatenate([np.full(k, np.inf), s])
    return Projection(
        right, left, sv, kind, num_exact=k, exact_eigenvalues=eigenvalues,
        gramian_ranks=(Rc.shape[1], Lo.shape[1]), _right=right, _left=left, E=E,
        solver_info=info,
    )


def _at_order(full: Projection, order: int) -> Projection:
    """``full.truncate(order)``, capping an order above ``max_order`` with a ReductionWarning."""
    if order > full.max_order:
        warn_at_caller(
            f"order {order} exceeds the numerical rank {full.max_order} of the {full.kind} "
            f"balancing (Gramian factor ranks {full.gramian_ranks}); using order {full.max_order}",
            ReductionWarning)
        order = full.max_order
    return full.truncate(order)


def low_rank_balanced_truncation(
    A, B, C, order: int, *, E=None, tol: float = 1e-10, stability_tol: float = 1e-12,
    rank_tol: float = 1e-12, max_iter: int = 300, num_eigs: int = 6,
    compress_tol: float | None = 1e-8,
) -> Projection:
    """Balanced truncation of ``E x' = A x + B u, y = C x`` by LR-ADI factors.

    Parameters
    ----------
    A, E : (n, n) scipy.sparse or dense; E None = I (E must be nonsingular).
    B : (n, m), C : (p, n) dense.
    order : int, r; at least ``num_exact``; capped at ``max_order`` with a ReductionWarning.
    tol : LR-ADI relative residual tolerance for both Gramians.
    stability_tol : eigenvalues with ``Re >= -stability_tol * ||A||_1 / ||E||_1`` are kept
        exactly (module docstring). Smaller than the dense default 1e-8 because ``||A||``
        grows like n^2 for diffusion: at n = 10^5 the slowest stable Burgers mode,
        ``-eps (2 pi)^2 ~ -0.02``, would count as marginal with 1e-8.
    rank_tol : relative cut-off for the singular values of ``Lo^T E Rc``.
    compress_tol : relative singular-value cut-off of the factor compression (``compress_columns``);
        None keeps the raw ADI factors.
    num_eigs : eigenvalues near 0 computed at first (doubled while all are marginal).

    Returns
    -------
    Projection (kind "bt", E set): V, W (n, r) with ``W^T E V = I``; ``singular_values``
    (num_exact + q,) = inf for the exact modes, then the computed Hankel singular values (not
    padded to n; the bound ``error_bound`` sums those); ``gramian_ranks`` the factor ranks.
    """
    A, B, C, E = check_descriptor_system(A, B, C, E)
    check_order(order, A.shape[0])
    stability_tol = check_positive(stability_tol, "stability_tol")
    rank_tol = check_positive(rank_tol, "rank_tol")
    threshold = stability_threshold(A, E, stability_tol)
    lam, Vm, Wm = marginal_eigenspaces(A, E, threshold, num_eigs)
    _warn_unstable(lam, threshold)
    deflation = (Vm, Wm) if lam.size else None
    controllability, observability = gramian_factors_lr_adi(
        A, B, C, E=E, tol=tol, max_iter=max_iter, deflation=deflation, compress_tol=compress_tol
    )
    Rc = _converged(controllability, "controllability")
    Lo = _converged(observability, "observability")
    exact_W = np.linalg.solve(Vm.T @ np.asarray(E.T @ Wm), Wm.T).T if lam.size else Wm
    info = _solver_info(controllability, observability)
    full = _square_root(Rc, Lo, E, Vm, exact_W, "bt", rank_tol, lam, info)
    return _at_order(full, order)


def _check_stabilizable(A, B, C, E, stability_tol: float, num_eigs: int) -> None:
    """PBH test on the marginal/unstable eigenvalues near 0: ``w^H B != 0``, ``C v != 0``."""
    threshold = stability_threshold(A, E, stability_tol)
    for left, M, what in ((True, B, "(A, B) is not stabilizable"),
                          (False, C, "(A, C) is not detectable")):
        lam, vecs = _marginal_pairs(A, E, threshold, left, num_eigs)
        for i in range(lam.size):
            group = np.abs(lam - lam[i]) <= 1e-8 * max(abs(lam[i]), threshold, 1e-300)
            basis = orthonormal_basis(vecs[:, group])
            test = basis.conj().T @ M if left else M @ basis
            smallest = np.linalg.svd(test, compute_uv=False)
            norm = np.linalg.norm(M, 2)
            if smallest.size < basis.shape[1] or smallest[-1] <= 1e-10 * norm:
                raise ValueError(
                    f"{what}: the marginal/unstable eigenvalue {lam[i]:.6g} of (A, E) is "
                    f"{'uncontrollable' if left else 'unobservable'} (PBH test); no stabilizing "
                    "Riccati solution exists"
                )


def low_rank_lqg_balanced_truncation(
    A, B, C, order: int, *, R=None, E=None, noise_input=None, tol: float = 1e-10,
    rank_tol: float = 1e-12, max_iter: int = 300, stability_tol: float = 1e-12,
    num_eigs: int = 6, compress_tol: float | None = 1e-8,
) -> Projection:
    """LQG balanced truncation of ``E x' = A x + B u, y = C x`` by RADI factors.

    Balances the stabilizing filter and control Riccati solutions (module docstring); A may be
    marginal or unstable, nothing is deflated. (A, B) must be stabilizable and (A, C)
    detectable: a PBH test on the eigenvalues near 0 (as in ``low_rank_balanced_truncation``)
    and RADI's convergence check raise ValueError otherwise.

    Parameters
    ----------
    A, E, B, C, order, tol, rank_tol, max_iter, stability_tol, num_eigs, compress_tol : as in
        ``low_rank_balanced_truncation`` (stability_tol, num_eigs: for the PBH test only).
    R : (m, m) SPD input weight of the control equation; identity when None.
    noise_input : (n, q) G of the filter equation (``... + G G^T = 0``); None: B.

    Returns
    -------
    Projection (kind "lqgbt", num_exact 0, E set); ``singular_values`` the computed LQG
    characteristic values, descending, not padded to n.
    """
    A, B, C, E = check_descriptor_system(A, B, C, E)
    check_order(order, A.shape[0])
    R = check_spd(R, "R", B.shape[1])
    rank_tol = check_positive(rank_tol, "rank_tol")
    _check_stabilizable(A, B, C, E, check_positive(stability_tol, "stability_tol"), num_eigs)
    radi = dict(E=E, tol=tol, max_iter=max_iter, compress_tol=compress_tol)
    G = B if noise_input is None else check_noise_input(noise_input, A.shape[0])
    filter_ = riccati_lr_radi(A, G, C, transpose=False, **radi)
    control = riccati_lr_radi(A, B, C, R=R, transpose=True, **radi)
    empty = np.zeros((A.shape[0], 0))
    full = _square_root(
        filter_.Z, control.Z, E, empty, empty, "lqgbt", rank_tol, np.zeros(0, complex),
        _solver_info(filter_, control),
    )
    return _at_order(full, order)
