"""Energy-preserving projection of a reduced quadratic term, NumPy float64.

Shapes: G3 (r, r, r), ``q(x)_a = Σ_bc G3[a, b, c] x_b x_c``; S (r, r) SPD weight.

Burgers' convective term conserves the FOM energy: ``xᵀ M q(x) = 0`` (M the mass matrix). A
Galerkin ROM with an M-orthonormal basis (POD with ``E = M``; test basis ``M V``) inherits it:
``x_rᵀ G_r(x_r, x_r) = (V x_r)ᵀ N(V x_r, V x_r) = 0``, so ``||x_r||²`` is conserved by the
convective term. A Petrov–Galerkin ROM (BT, LQG-BT, QB-BT: ``W ≠ M V``) conserves neither
``||x_r||²`` nor the lifted energy ``||V x_r||_M²`` in general; ``energy_rate`` measures it.

``energy_preserving(G3, S)`` returns the Frobenius-nearest tensor (in S-weighted coordinates)
that is symmetric in (b, c) and conserves ``x_rᵀ S x_r``: with ``y = S^½ x`` the term is
``H = S^½ G3(S^-½ ·, S^-½ ·)``, made symmetric in its last two indices, and its fully
symmetric part (the only part that enters the cubic form ``yᵀ H(y, y)``) is removed. It does
not change the linear part: whether the ROM's energy decays also needs
``S A_r + A_rᵀ S ≤ 0``, which BT's balanced A_r only has in its Gramian's norm.
"""

from __future__ import annotations

import numpy as np

from torch_ilqr.reduction._checks import as_matrix, as_quadratic_tensor


def _sqrt_weight(S, r: int):
    if S is None:
        return None, None
    S = as_matrix(S, "S")
    if S.shape != (r, r):
        raise ValueError(f"S must have shape ({r}, {r}) like G3, got {S.shape}")
    w, U = np.linalg.eigh(0.5 * (S + S.T))
    if w[0] <= 0:
        raise ValueError(f"S must be symmetric positive definite, smallest eigenvalue {w[0]:.3g}")
    return (U * np.sqrt(w)) @ U.T, (U / np.sqrt(w)) @ U.T


def _transform(G3, L, R):
    """L G3(R ·, R ·): the tensor of q in the coordinates y = L⁻¹... with x = R y."""
    return np.einsum("ia,abc,bj,ck->ijk", L, G3, R, R, optimize=True)


def fully_symmetric_part(G3: np.ndarray) -> np.ndarray:
    """The average of G3 over the 6 permutations of its indices (r, r, r)."""
    perms = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]
    return sum(G3.transpose(p) for p in perms) / 6.0


def energy_preserving(G3, S=None) -> np.ndarray:
    """G3 (r, r, r) made energy-conserving: ``xᵀ S q(x) = 0`` for every x (module docstring).

    S (r, r) symmetric positive definite, None for the identity (conserve ``||x_r||²``).
    """
    G3 = as_quadratic_tensor(G3, np.shape(G3)[0])
    half, inv_half = _sqrt_weight(S, G3.shape[0])
    H = G3 if S is None else _transform(G3, half, inv_half)
    H = H - fully_symmetric_part(H)
    return H if S is None else _transform(H, inv_half, half)


def energy_rate(G3, x, S=None) -> np.ndarray:
    """``xᵀ S q(x)`` (...,) for states x (..., r): the convective term's energy production
    (``d/dt ½ xᵀ S x`` under ``x' = q(x)``); 0 for an energy-preserving term."""
    G3 = np.asarray(G3, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    q = np.einsum("abc,...b,...c->...a", G3, x, x)
    Sx = x if S is None else x @ np.asarray(S, dtype=np.float64).T
    return np.einsum("...a,...a->...", Sx, q)


def energy_weight(projection) -> np.ndarray:
    """S = diag(1/σ_i) (r, r) of a balancing projection of order r (σ its singular values;
    1 for modes kept exactly, whose σ is not finite): for BT and QB-BT the reduced A_r has
    ``A_r Σ + Σ A_rᵀ ≤ 0``, so with this S the unforced ROM energy ``x_rᵀ S x_r`` of an
    energy-preserving quadratic term cannot grow."""
    s = np.asarray(projection.singular_values[: projection.order], dtype=np.float64)
    return np.diag(np.where(np.isfinite(s), 1.0 / s, 1.0))
