"""Balanced truncation of quadratic-bilinear systems with truncated Gramians, dense NumPy.

System ``x' = A x + G (x ⊗ x) + B u, y = C x``; A (n, n), G (n, n²) or G3 (n, n, n), B (n, m),
C (p, n); a Projection holds V, W (n, r).

Benner & Goyal (2017), "Balanced truncation model order reduction for quadratic-bilinear
control systems" (arXiv:1705.00160), Sec. 3 (no bilinear N_k terms here): the truncated
Gramians add one Lyapunov equation each to those of BT,

    A P_l + P_l Aᵀ + B Bᵀ = 0,        A P + P Aᵀ + B Bᵀ + G (P_l ⊗ P_l) Gᵀ = 0,
    Aᵀ Q_l + Q_l A + Cᵀ C = 0,        Aᵀ Q + Q A + Cᵀ C + G⁽²⁾ (P_l ⊗ Q_l) G⁽²⁾ᵀ = 0,

with G⁽²⁾ the mode-2 matricization of G3 (symmetrized in its last two indices):
``[G (P ⊗ P) Gᵀ]_ii' = Σ G3[i,j,k] G3[i',j',k'] P_jj' P_kk'`` and
``[G⁽²⁾ (P ⊗ Q) G⁽²⁾ᵀ]_jj' = Σ G3[i,j,k] G3[i',j',k'] Q_ii' P_kk'``. For G = 0 they are BT's.
(P, Q) are then balanced by the square-root method of ``balanced``.

Marginal/unstable modes (the periodic Burgers mean mode, λ = 0): as in ``balanced_truncation``,
an ordered Schur split keeps them exactly; the stable part ``(Ws^T A Vs, Ws^T G (Vs ⊗ Vs),
Ws^T B, C Vs)`` is balanced. Its Gramians therefore weigh only the quadratic coupling inside
the stable subspace, not the cross terms with the kept modes (the ROM itself projects all of G).
There is no a-priori error bound (``Projection.error_bound`` raises).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torch_ilqr._internal.validation import check_positive
from torch_ilqr.reduction._checks import as_quadratic_tensor, check_order, check_system
from torch_ilqr.reduction.balanced import _balance, _spectral_split, _warn_unstable
from torch_ilqr.reduction.gramians import lyapunov_pair, psd_factor
from torch_ilqr.reduction.projection import Projection


@dataclass(frozen=True)
class QuadraticGramians:
    """P, Q (n, n): the truncated QB Gramians; P_linear, Q_linear (n, n): BT's Gramians."""

    P: np.ndarray
    Q: np.ndarray
    P_linear: np.ndarray
    Q_linear: np.ndarray


def quadratic_gramian_terms(G3: np.ndarray, P: np.ndarray, Q: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """``G (P ⊗ P) Gᵀ`` and ``G⁽²⁾ (P ⊗ Q) G⁽²⁾ᵀ`` (n, n) for G3 (n, n, n), P, Q (n, n).

    O(n⁴) work, never an n² x n² matrix."""
    GP = np.einsum("ijk,kl->ijl", G3, P)          # Σ_k G3[i,j,k] P[k,k']
    GPP = np.einsum("ijl,jm->iml", GP, P)         # and Σ_j ... P[j,j']
    reach = np.einsum("iml,aml->ia", GPP, G3)
    QG = np.einsum("ai,ijl->ajl", Q, GP)          # Σ_i Q[i',i] G3[i,j,k] P[k,k']
    obs = np.einsum("ajl,abl->jb", QG, G3)
    return 0.5 * (reach + reach.T), 0.5 * (obs + obs.T)


def truncated_gramians(A, G, B, C) -> QuadraticGramians:
    """The truncated Gramians of a QB system with stable A (two sign iterations, O(n⁴) for
    the quadratic terms). Raises ValueError when A is not stable."""
    A, B, C = check_system(A, B, C)
    G3 = as_quadratic_tensor(G, A.shape[0])
    return _gramians(A, G3, B, C)


def _gramians(A, G3, B, C) -> QuadraticGramians:
    P_l, Q_l = lyapunov_pair(A, B @ B.T, C.T @ C)
    reach, obs = quadratic_gramian_terms(G3, P_l, Q_l)
    P2, Q2 = lyapunov_pair(A, reach, obs)
    return QuadraticGramians(P_l + P2, Q_l + Q2, P_l, Q_l)


def quadratic_balanced_truncation(A, G, B, C, order: int, *, input_scale: float = 1.0,
                                  stability_tol: float = 1e-8,
                                  rank_tol: float | None = None) -> Projection:
    """Balanced truncation of ``x' = A x + G (x ⊗ x) + B u, y = C x`` with the truncated QB
    Gramians (module docstring).

    Parameters
    ----------
    A, B, C : (n, n), (n, m), (p, n) array-likes or torch tensors.
    G : (n, n²), (n, n, n), or a torch ``QuadraticTerm`` (its ``dense()``).
    order : int
        r, ``num_exact <= r <= n``; capped at the numerical rank with a ReductionWarning.
    input_scale : float
        γ > 0: the Gramians are those of the inputs γ u (B replaced by γ B; the ROM keeps B).
        Unlike BT's, QB Gramians are not invariant under input scaling: P_l grows as γ², the
        quadratic part of P as γ⁴; γ should be the inputs' typical size (Benner & Goyal discuss
        the same scaling freedom).
    stability_tol, rank_tol : as in ``balanced_truncation`` (dense).

    Returns
    -------
    Projection
        ``kind="qbbt"``, V, W (n, r) with ``Wᵀ V = I``; ``singular_values`` the square roots
        of eig(P Q) of the stable part (inf for the modes kept exactly).
    """
    A, B, C = check_system(A, B, C)
    n = A.shape[0]
    order = check_order(order, n)
    G3 = as_quadratic_tensor(G, n)
    stability_tol = check_positive(stability_tol, "stability_tol")
    rank_tol = None if rank_tol is None else check_positive(rank_tol, "rank_tol")
    gamma = check_positive(input_scale, "input_scale")
    split = _spectral_split(A, B, C, stability_tol)
    _warn_unstable(split, stability_tol * np.linalg.norm(A, 1))
    if split.Vs is None:
        Gs = G3
    else:
        Gs = np.einsum("ia,ijk,jb,kc->abc", split.Ws, G3, split.Vs, split.Vs, optimize=True)

    def factors(As, Bs, Cs, rtol):
        gram = _gramians(As, Gs, gamma * Bs, Cs)
        return psd_factor(gram.P, rtol), psd_factor(gram.Q, rtol)

    return _balance(split, "qbbt", factors, rank_tol).truncate(order)
