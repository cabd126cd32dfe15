"""Model reduction by balanced truncation (BT) and LQG balanced truncation, NumPy/SciPy float64.

Runs once, at set-up; ``Projection`` holds V, W (n, r) with ``W.T @ V = I``, and the ROM of
``x' = A x + B u, y = C x`` is ``(W.T @ A @ V, W.T @ B, C @ V)``.
"""

from torch_ilqr.reduction.balanced import (
    balanced_truncation,
    hankel_singular_values,
    lqg_balanced_truncation,
    lqg_characteristic_values,
)
from torch_ilqr.reduction.projection import Projection, ReductionWarning
from torch_ilqr.reduction.tustin import inverse_tustin, tustin

__all__ = [
    "Projection",
    "ReductionWarning",
    "balanced_truncation",
    "hankel_singular_values",
    "inverse_tustin",
    "lqg_balanced_truncation",
    "lqg_characteristic_values",
    "tustin",
]
