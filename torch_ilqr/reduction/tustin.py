"""Bilinear (Tustin) transformation between continuous and discrete time, balanced form.

Shapes: A (n, n), B (n, m), C (p, n), D (p, m); same for the discrete (Ad, Bd, Cd, Dd).
With ``a = 2 / dt`` and ``M = (a I - A)^-1``::

    Ad = M (a I + A),  Bd = sqrt(2 a) M B,  Cd = sqrt(2 a) C M,  Dd = D + C M B.

The transfer functions agree, ``G_d(z) = G(a (z - 1) / (z + 1))``, as for the usual
(``scipy.signal.cont2discrete(..., method="bilinear")``) form, which has the same Ad and Dd but
puts all of the scaling on B. Splitting ``sqrt(2 a) = 2 / sqrt(dt)`` evenly between B and C makes
the Gramians equal: ``Ad P Ad^T - P + Bd Bd^T = M (2a) (A P + P A^T + B B^T) M^T``, so the
continuous and discrete Gramians, and hence the Hankel singular values, coincide exactly.
"""

from __future__ import annotations

import numpy as np

from torch_ilqr._internal.validation import check_positive
from torch_ilqr.reduction._checks import as_matrix, check_system


def _check_lti(A, B, C, D) -> tuple[np.ndarray, ...]:
    A, B, C = check_system(A, B, C)
    D = as_matrix(D, "D")
    if D.shape != (C.shape[0], B.shape[1]):
        raise ValueError(f"D must have shape ({C.shape[0]}, {B.shape[1]}), got {D.shape}")
    return A, B, C, D


def _inverse(S: np.ndarray, what: str) -> np.ndarray:
    """S^-1, or a ValueError saying which eigenvalue makes S (numerically) singular."""
    try:
        Si = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        Si = None
    if Si is None or np.linalg.norm(S, 1) * np.linalg.norm(Si, 1) > 1e-3 / np.finfo(float).eps:
        raise ValueError(f"the bilinear transformation is singular: {what}")
    return Si


def tustin(A, B, C, D, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous ``(A, B, C, D)`` -> discrete ``(Ad, Bd, Cd, Dd)`` with step dt (balanced form).

    Raises ValueError if A has (numerically) the eigenvalue 2 / dt.
    """
    A, B, C, D = _check_lti(A, B, C, D)
    a, I = 2.0 / check_positive(dt, "dt"), np.eye(A.shape[0])
    M = _inverse(a * I - A, f"A has an eigenvalue at 2/dt = {a:g}")
    s = np.sqrt(2.0 * a)
    return M @ (a * I + A), s * (M @ B), s * (C @ M), D + C @ M @ B


def inverse_tustin(
    Ad, Bd, Cd, Dd, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Discrete ``(Ad, Bd, Cd, Dd)`` -> continuous ``(A, B, C, D)``; inverse of ``tustin``.

    With ``N = (Ad + I)^-1``: ``A = a N (Ad - I)``, ``B = sqrt(2 a) N Bd``,
    ``C = sqrt(2 a) Cd N``, ``D = Dd - Cd N Bd``. Raises ValueError if Ad has the eigenvalue -1.
    """
    Ad, Bd, Cd, Dd = _check_lti(Ad, Bd, Cd, Dd)
    a, I = 2.0 / check_positive(dt, "dt"), np.eye(Ad.shape[0])
    N = _inverse(Ad + I, "Ad has an eigenvalue at -1")
    s = np.sqrt(2.0 * a)
    return a * (N @ (Ad - I)), s * (N @ Bd), s * (Cd @ N), Dd - Cd @ N @ Bd
