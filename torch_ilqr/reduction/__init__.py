"""Model reduction by balanced truncation (BT) and LQG balanced truncation, NumPy/SciPy float64.

Runs once, at set-up; ``Projection`` holds V, W (n, r) with ``W.T @ V = I``, and the ROM of
``x' = A x + B u, y = C x`` is ``(W.T @ A @ V, W.T @ B, C @ V)``.

Large sparse descriptor systems ``E x' = A x + B u`` (``large_scale``, ``low_rank``): low-rank
Gramian factors by LR-ADI / RADI; then ``W.T @ E @ V = I`` and ``Projection.explicit()`` gives
the projection of the explicit system ``x' = E^-1 A x + E^-1 B u``.

ROMs that see the quadratic term (docs/rom_comparison.md): ``pod`` (snapshots),
``quadratic_balanced_truncation`` (truncated QB Gramians), ``operator_inference`` (a quadratic
ROM learned by least squares), ``energy_preserving`` (a reduced G that conserves ||x_r||²).
"""

from torch_ilqr.reduction.balanced import (
    LOW_RANK_MIN_STATES,
    balanced_truncation,
    hankel_singular_values,
    lqg_balanced_truncation,
    lqg_characteristic_values,
)
from torch_ilqr.reduction.energy import energy_preserving, energy_rate, energy_weight
from torch_ilqr.reduction.initial_state import initial_state_inputs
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
from torch_ilqr.reduction.opinf import (
    OpInfFit,
    QuadraticOperators,
    backward_differences,
    fit_diagnosis,
    operator_inference,
    opinf_rom,
    select_regularization,
    simulate_backward_euler,
    trajectory_samples,
)
from torch_ilqr.reduction.pod import pod, pod_projection
from torch_ilqr.reduction.projection import Projection, ReductionWarning
from torch_ilqr.reduction.quadratic_balanced import (
    QuadraticGramians,
    quadratic_balanced_truncation,
    truncated_gramians,
)
from torch_ilqr.reduction.tustin import inverse_tustin, tustin

__all__ = [
    "LOW_RANK_MIN_STATES",
    "LowRankFactor",
    "Projection",
    "QuadraticGramians",
    "QuadraticOperators",
    "ReductionWarning",
    "backward_differences",
    "balanced_truncation",
    "energy_preserving",
    "energy_rate",
    "energy_weight",
    "fit_diagnosis",
    "gramian_factors_lr_adi",
    "hankel_singular_values",
    "initial_state_inputs",
    "inverse_tustin",
    "lqg_balanced_truncation",
    "lqg_characteristic_values",
    "low_rank_balanced_truncation",
    "low_rank_lqg_balanced_truncation",
    "lyapunov_lr_adi",
    "lyapunov_residual_norm",
    "OpInfFit",
    "operator_inference",
    "opinf_rom",
    "pod",
    "pod_projection",
    "quadratic_balanced_truncation",
    "riccati_lr_radi",
    "riccati_residual_norm",
    "select_regularization",
    "trajectory_samples",
    "simulate_backward_euler",
    "truncated_gramians",
    "tustin",
]
