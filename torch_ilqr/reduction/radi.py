"""RADI for large sparse Riccati equations F X Gᵀ + G X Fᵀ − G X Q Qᵀ X Gᵀ + H Hᵀ = 0
(residual Hamiltonian shifts; module docstring of ``low_rank``).  Returns real factors Z."""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from torch_ilqr._internal.validation import check_positive
from torch_ilqr.reduction._checks import check_spd
from torch_ilqr.reduction.factors import (
    LowRankFactor,
    _columns,
    _count,
    _gram_norm,
    _rows,
    orthonormal_basis,
    pencil,
)
from torch_ilqr.reduction.lr_adi import _assemble, _small_norm
from torch_ilqr.reduction.shifted_solves import _real_block, _ShiftedSolver

# --- RADI -----------------------------------------------------------------------------------


def _riccati_forms(A, B, C, E, R, transpose: bool):
    """(F, G, Q, H) of the F-form, R (weight of the quadratic term) folded into Q."""
    F, G = pencil(A, E, transpose)
    n = F.shape[0]
    B, C = _columns(B, "B", n), _rows(C, "C", n)
    if transpose:  # control: A^T X E + E^T X A - E^T X B R^-1 B^T X E + C^T C = 0
        quad, rhs = B, C.T
    else:  # filter: A X E^T + E X A^T - E X C^T R^-1 C X E^T + B B^T = 0
        quad, rhs = C.T, B
    L = np.linalg.cholesky(check_spd(R, "R", quad.shape[1]))
    return F, G, scipy.linalg.solve_triangular(L, quad.T, lower=True).T, rhs


def riccati_lr_radi(
    A, B, C, *, E=None, R=None, transpose: bool = False, tol: float = 1e-10,
    max_iter: int = 300, compress_tol: float | None = 1e-8,
) -> LowRankFactor:
    """Stabilizing low-rank Riccati solution ``X ~ Z Z^T`` by RADI.

    ``transpose=False`` (filter): ``A X E^T + E X A^T - E X C^T R^-1 C X E^T + B B^T = 0``;
    ``transpose=True`` (control): ``A^T X E + E^T X A - E^T X B R^-1 B^T X E + C^T C = 0``.

    Parameters
    ----------
    A, E : (n, n) scipy.sparse or dense (E None = I). A may be marginal or unstable.
    B : (n, m), C : (p, n) dense. R : SPD weight, (p, p) for the filter, (m, m) for the control
        form; identity when None.
    tol : stop when ``||R_k^T R_k||_2 / ||H^T H||_2 <= tol`` (H = B, resp. C^T; ``R_k R_k^T`` is
        the residual of the current iterate).

    Returns
    -------
    LowRankFactor with Z (n, k) and ``feedback`` K (``E X C^T R^-1/2`` resp. ``E^T X B R^-1/2``).

    Raises
    ------
    ValueError when RADI does not converge in max_iter steps or diverges, which it does when
    no stabilizing solution exists ((A, B) not stabilizable or (A, C) not detectable).
    """
    F, G, Q, H = _riccati_forms(A, B, C, E, R, transpose)
    tol = check_positive(tol, "tol")
    max_iter = _count(max_iter, "max_iter")
    n = F.shape[0]
    rhs_norm = _gram_norm(H)
    if rhs_norm == 0.0:
        z = np.zeros((n, 0))
        return LowRankFactor(z, np.zeros(0), 0, np.zeros(0, complex), True, np.zeros(Q.shape))
    solve = _ShiftedSolver(F, G)
    Res, K = H.copy(), np.zeros(Q.shape)
    blocks, norms, used, recent = [], [], [], [H]
    while len(used) < max_iter:
        s = _hamiltonian_shift(F, G, Q, K, Res, recent)
        pair = [s] if s.imag == 0 else [s, np.conj(s)]
        Zc = []
        for sigma in pair:
            V, Res, K = _radi_step(solve, sigma, Res, K, Q, G)
            Zc.append(V)
            used.append(sigma)
        Zc = np.hstack(Zc)
        if np.iscomplexobj(Zc):
            Res, K = Res.real, K.real
        blocks.append(_real_block(Zc))
        recent = (recent + [blocks[-1]])[-2:]
        norms.append(_gram_norm(Res) / rhs_norm)
        if not np.isfinite(norms[-1]) or norms[-1] > 1e12:
            break
        if norms[-1] <= tol:
            Z = _assemble(blocks, compress_tol)
            return LowRankFactor(Z, np.array(norms), len(used), np.array(used), True, K)
    raise ValueError(
        f"RADI did not converge: relative Riccati residual {norms[-1]:.3g} > tol={tol:g} after "
        f"{len(used)} steps; no stabilizing solution ((A, B) not stabilizable or (A, C) not "
        "detectable?) or max_iter too small"
    )


def _radi_step(solve, sigma: complex, Res, K, Q, G):
    """One RADI step: (factor block V Y^-1/2, new residual factor, new feedback)."""
    scale = np.sqrt(-2.0 * sigma.real)
    S = solve(sigma, np.hstack([Res, K]))  # (F + s G)^-1 [Res, K]
    SR, SK = S[:, :Res.shape[1]], S[:, Res.shape[1]:]
    # Sherman-Morrison-Woodbury for (F + s G - K Q^T)^-1 Res
    small = np.eye(Q.shape[1]) - Q.T @ SK
    V = scale * (SR + SK @ np.linalg.solve(small, Q.T @ SR))
    VQ = V.conj().T @ Q
    Y = np.eye(V.shape[1]) - (VQ @ VQ.conj().T) / (2.0 * sigma.real)
    L = np.linalg.cholesky(Y)
    Vt = scipy.linalg.solve_triangular(L, V.conj().T, lower=True).conj().T  # V L^-H
    GVt = np.asarray(G @ Vt)
    Lh_inv = scipy.linalg.solve_triangular(L, np.eye(L.shape[0]), lower=True)  # L^-1
    Res = Res + scale * GVt @ Lh_inv
    K = K + GVt @ (scipy.linalg.solve_triangular(L, VQ, lower=True))
    return Vt, Res, K


def _hamiltonian_shift(F, G, Q, K, Res, recent) -> complex:
    """Residual Hamiltonian shift: the stable eigenvalue of the residual equation's Hamiltonian,
    projected onto the latest blocks, with the largest X-part of its eigenvector."""
    U = orthonormal_basis(np.hstack(recent))
    Gp = U.T @ np.asarray(G @ U)
    Fp = U.T @ np.asarray(F @ U) - (U.T @ K) @ (Q.T @ U)
    Qp, Hp = U.T @ Q, np.linalg.solve(Gp, U.T @ Res)
    At = np.linalg.solve(Gp, Fp)  # closed loop of the projected residual equation
    k = At.shape[0]
    Ham = np.block([[At.T, -Qp @ Qp.T], [-Hp @ Hp.T, -At]])
    lam, vec = scipy.linalg.eig(Ham)
    stable = np.isfinite(lam) & (lam.real < 0)
    if not stable.any():
        raise ValueError(
            "RADI: the projected Hamiltonian has no stable eigenvalue (no stabilizing solution: "
            "(A, B) not stabilizable or (A, C) not detectable?)"
        )
    lam, vec = lam[stable], vec[:, stable]
    weight = np.linalg.norm(vec[k:], axis=0) / np.linalg.norm(vec, axis=0)
    s = complex(lam[np.argmax(weight)])
    return complex(s.real, 0.0) if abs(s.imag) <= 1e-8 * abs(s) else s


def riccati_residual_norm(
    A, B, C, Z, *, E=None, R=None, transpose: bool = False
) -> float:
    """Relative 2-norm of the Riccati residual of ``X = Z Z^T``, without n x n matrices.

    Filter (``transpose=False``): ``A X E^T + E X A^T - E X C^T R^-1 C X E^T + B B^T``, relative
    to ``||B^T B||_2``; control (``transpose=True``): ``A^T X E + E^T X A - E^T X B R^-1 B^T X E
    + C^T C``, relative to ``||C C^T||_2``. Z (n, k).
    """
    F, G, Q, H = _riccati_forms(A, B, C, E, R, transpose)
    Z = _columns(Z, "Z", F.shape[0])
    k, m = Z.shape[1], H.shape[1]
    ZQ = Z.T @ Q
    M = np.zeros((2 * k + m,) * 2)
    M[:k, k:2 * k] = M[k:2 * k, :k] = np.eye(k)
    M[k:2 * k, k:2 * k] = -ZQ @ ZQ.T
    M[2 * k:, 2 * k:] = np.eye(m)
    U = np.hstack([np.asarray(F @ Z), np.asarray(G @ Z), H])
    return _small_norm(U, M) / _gram_norm(H)
