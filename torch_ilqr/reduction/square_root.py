"""The square-root method (Algorithm 2, steps 8-10) on Gramian factors, dense or low-rank."""

from __future__ import annotations

import numpy as np


def square_root_balance(Rc: np.ndarray, Lo: np.ndarray, *, rank_tol: float, num_exact: int,
                        kind: str, E=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Balancing bases of P = Rc Rcᵀ and Q = Lo Loᵀ (Rc (n, kc), Lo (n, ko)).

    With U Σ Yᵀ = Loᵀ E Rc (E = I when None), returns V = Rc Y_q Σ_q^{-1/2} (n, q),
    W = Lo U_q Σ_q^{-1/2} (n, q) and every singular value σ (descending), so that
    Wᵀ E V = I_q; q counts the σ_i > rank_tol · σ_1.  ``num_exact`` modes kept exactly beside
    them (split off before): a ValueError when there is nothing at all to keep.
    """
    if Rc.shape[1] and Lo.shape[1]:
        ERc = Rc if E is None else np.asarray(E @ Rc)
        U, s, Yt = np.linalg.svd(Lo.T @ ERc, full_matrices=False)
    else:  # B or C lies in the exactly kept subspace (or is zero)
        U, s, Yt = np.zeros((Lo.shape[1], 0)), np.zeros(0), np.zeros((0, Rc.shape[1]))
    q = int(np.count_nonzero(s > rank_tol * s[0])) if s.size and s[0] > 0 else 0
    if num_exact + q == 0:
        raise ValueError(
            f"all {'LQG characteristic' if kind == 'lqgbt' else 'Hankel singular'} values are "
            "zero: the system has no controllable and observable part (is B or C zero?)"
        )
    scale = 1.0 / np.sqrt(s[:q])
    return (Rc @ Yt[:q].T) * scale, (Lo @ U[:, :q]) * scale, s
