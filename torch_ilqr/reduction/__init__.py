"""Model reduction by balanced truncation (BT) and LQG balanced truncation, NumPy/SciPy float64.

Runs once, at set-up; ``Projection`` holds V, W (n, r) with ``W.T @ V = I``, and the ROM of
``x' = A x + B u, y = C x`` is ``(W.T @ A @ V, W.T @ B, C @ V)``.

Large sparse descriptor systems ``E x' = A x + B u`` (``large_scale``, ``low_rank``): low-rank
Gramian factors by LR-ADI / RADI; then ``W.T @ E @ V = I`` and ``Projection.explicit()`` gives
the projection of the explicit system ``x' = E^-1 A x + E^-1 B u``.
"""

from torch_ilqr.reduction.balanced import (
    LOW_RANK_MIN_STATES,
    balanced_truncation,
    hankel_singular_values,
    lqg_balanced_truncation,
    lqg_characteristic_values,
)
from torch_ilqr.reduction.large_scale import (
    low_rank_balanced_truncation,
    low_rank_lqg_balanced_truncation,
)
from torch_ilqr.reduction.low_rank import (
    LowRankFactor,
    gramian_factors_lr_adi,
    lyapunov_lr_adi,
    lyapunov_residual_norm,
    riccati_lr_radi,
    riccati_residual_norm,
)
from torch_ilqr.reduction.projection import Projection, ReductionWarning
from torch_ilqr.reduction.tustin import inverse_tustin, tustin

__all__ = [
    "LOW_RANK_MIN_STATES",
    "LowRankFactor",
    "Projection",
    "ReductionWarning",
    "balanced_truncation",
    "gramian_factors_lr_adi",
    "hankel_singular_values",
    "inverse_tustin",
    "lqg_balanced_truncation",
    "lqg_characteristic_values",
    "low_rank_balanced_truncation",
    "low_rank_lqg_balanced_truncation",
    "lyapunov_lr_adi",
    "lyapunov_residual_norm",
    "riccati_lr_radi",
    "riccati_residual_norm",
    "tustin",
]
