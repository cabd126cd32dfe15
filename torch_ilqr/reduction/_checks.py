"""Argument checks for the reduction module (NumPy).

Each raises a ValueError that names the argument and says what was expected and what was given.
"""

from __future__ import annotations

import numbers

import numpy as np


def as_float_array(value, name: str, min_ndim: int) -> np.ndarray:
    """``value`` (array-like or torch tensor) as a float64 array of at least ``min_ndim``
    dims (finiteness is checked where it is used)."""
    if hasattr(value, "detach"):  # a torch tensor, without importing torch
        value = value.detach().cpu().numpy()
    out = np.asarray(value, dtype=np.float64)
    if out.ndim < min_ndim:
        raise ValueError(f"{name} must have at least {min_ndim} dims, got shape {out.shape}")
    return out


def as_matrix(value, name: str) -> np.ndarray:
    """``value`` (array-like or torch tensor) as a finite float64 2-D array, copied."""
    if hasattr(value, "detach"):  # a torch tensor, without importing torch
        value = value.detach().cpu().numpy()
    try:
        if np.iscomplexobj(value):
            raise TypeError
        M = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        msg = f"{name} must be a real array-like of numbers, got {type(value)!r}"
        raise ValueError(msg) from exc
    if M.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {M.shape}")
    if not np.isfinite(M).all():
        bad = int((~np.isfinite(M)).sum())
        raise ValueError(f"{name} must be finite, but {bad} of its {M.size} entries are inf/nan")
    return M


def check_system(A, B, C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A (n, n), B (n, m), C (p, n) as float64 arrays; m, p >= 1."""
    A, B, C = as_matrix(A, "A"), as_matrix(B, "B"), as_matrix(C, "C")
    n = A.shape[0]
    if A.shape != (n, n) or n == 0:
        raise ValueError(f"A must be a non-empty square matrix (n, n), got shape {A.shape}")
    if B.shape[0] != n or B.shape[1] == 0:
        raise ValueError(f"B must have shape ({n}, m) with m >= 1, got {B.shape}")
    if C.shape[1] != n or C.shape[0] == 0:
        raise ValueError(f"C must have shape (p, {n}) with p >= 1, got {C.shape}")
    return A, B, C


def check_noise_input(value, n: int) -> np.ndarray:
    """A noise input matrix G (n, q), q >= 1, as a float64 array."""
    G = as_matrix(value, "noise_input")
    if G.shape[0] != n or G.shape[1] == 0:
        raise ValueError(f"noise_input must have shape ({n}, q) with q >= 1, got {G.shape}")
    return G


def check_order(order, n: int) -> int:
    """An integer 1 <= order <= n."""
    if isinstance(order, bool) or not isinstance(order, numbers.Integral):
        raise ValueError(f"order must be an integer, got {order!r}")
    if not 1 <= order <= n:
        raise ValueError(f"order must satisfy 1 <= order <= n = {n}, got {order}")
    return int(order)


def check_spd(value, name: str, m: int) -> np.ndarray:
    """A symmetric positive definite (m, m) matrix; None gives the identity."""
    if value is None:
        return np.eye(m)
    M = as_matrix(value, name)
    if M.shape != (m, m):
        raise ValueError(f"{name} must have shape ({m}, {m}), got {M.shape}")
    asym = np.abs(M - M.T).max()
    if asym > 1e-12 * max(np.abs(M).max(), 1.0):
        raise ValueError(f"{name} must be symmetric, but max|{name} - {name}^T| = {asym:.3g}")
    lo = np.linalg.eigvalsh(M).min()
    if lo <= 0:
        raise ValueError(
            f"{name} must be symmetric positive definite, but its smallest eigenvalue is {lo:.3g}"
        )
    return 0.5 * (M + M.T)


def as_quadratic_tensor(G, n: int) -> np.ndarray:
    """G3 (n, n, n), symmetric in its last two indices, from G (n, n²), G3 (n, n, n) or an
    object with ``dense()`` (a torch ``QuadraticTerm``): ``G (x ⊗ x) = Σ_jk G3[i, j, k] x_j x_k``.
    """
    if hasattr(G, "dense") and callable(G.dense):
        G = G.dense()
    G = np.asarray(G.detach().cpu().numpy() if hasattr(G, "detach") else G, dtype=np.float64)
    if G.shape == (n, n * n):
        G = G.reshape(n, n, n)
    if G.shape != (n, n, n):
        raise ValueError(f"G must have shape ({n}, {n * n}) or ({n}, {n}, {n}), got {G.shape}")
    if not np.isfinite(G).all():
        raise ValueError("G must be finite")
    return 0.5 * (G + G.transpose(0, 2, 1))
