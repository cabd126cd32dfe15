"""iLQR's line-search options: the step sizes tried, the sufficient-decrease test and the
schedule of the regularization shift on Q_uu (``ILQR(..., line_search=LineSearch(...))``);
the stage models of the proximal step control (``ProximalModel``)."""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from torch_ilqr.costs.base import StageModels
from torch_ilqr.lq.riccati import _quadratic_models

DEFAULT_ALPHAS = tuple(0.5**i for i in range(10))
STEP_CONTROLS = ("relative", "proximal")


@dataclasses.dataclass(frozen=True)
class LineSearch:
    """Options of the line search and its regularization: ``ILQR(..., line_search=
    LineSearch(...))`` (line search on); ``ILQR``'s keywords of the same names build one.

    alphas: the step sizes tried, largest first, in (0, 1].  armijo: the sufficient-decrease
    fraction of the model's expected decrease.  regularization: the first shift μ (with
    line_search=False a fixed one).  reg_factor, reg_min, reg_max: the shift's schedule
    (× reg_factor after a failed step, ÷ after a success, 0 below reg_min,
    LINE_SEARCH_FAILED above reg_max).  step_control: "relative" (μ tr Q_uu / m) or
    "proximal" (an absolute μ with a trust-region update; docs/general_costs.md).
    """

    alphas: tuple[float, ...] = DEFAULT_ALPHAS
    armijo: float = 1e-4
    regularization: float = 0.0
    reg_factor: float = 10.0
    reg_min: float = 1e-8
    reg_max: float = 1e8
    step_control: str = "relative"

    def __post_init__(self):
        alphas = tuple(float(a) for a in self.alphas)
        if not alphas or any(not 0 < a <= 1 for a in alphas):
            raise ValueError(f"alphas must be a non-empty sequence in (0, 1], got {alphas}")
        object.__setattr__(self, "alphas", alphas)
        for name in ("armijo", "regularization", "reg_factor", "reg_min", "reg_max"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if not self.regularization >= 0:
            raise ValueError(f"regularization must be >= 0, got {self.regularization}")
        if self.step_control not in STEP_CONTROLS:
            raise ValueError(f"step_control must be one of {STEP_CONTROLS}, got "
                             f"{self.step_control!r}")


def line_search_options(line_search, **keywords) -> tuple[bool, LineSearch]:
    """ILQR's ``line_search`` (bool or LineSearch) and the keywords of LineSearch's fields as
    (line search on, options); a LineSearch together with a changed keyword is an error."""
    if isinstance(line_search, LineSearch):
        default = LineSearch()
        changed = sorted(k for k, v in LineSearch(**keywords).__dict__.items()
                         if v != getattr(default, k))
        if changed:
            raise ValueError(f"line_search=LineSearch(...) and the keywords {changed} both "
                             "given: set them in the LineSearch")
        return True, line_search
    return bool(line_search), LineSearch(**keywords)


class ProximalModel(StageModels):
    """The cost's quadratic stage models plus μ|δu_k|²/2 per member (Q_uu + μI with an
    absolute μ: a proximal term on the control step), on the half-cost scale of
    ``AutodiffCost.quadratize``.  mu (B,)."""

    def __init__(self, cost, mu: Tensor):
        self.cost, self.mu = cost, mu

    def quadratize(self, X: Tensor, U: Tensor) -> tuple[Tensor, Tensor]:
        if isinstance(self.cost, StageModels):
            L, LN = self.cost.quadratize(X, U)
        else:
            Ls, LN = _quadratic_models(self.cost, X, U, small=False)
            L = torch.stack(Ls, dim=1)
        n, m = X.shape[-1], U.shape[-1]
        L = L.clone()
        L[..., 1 + n:, 1 + n:] += self.mu[:, None, None, None] * torch.eye(
            m, dtype=L.dtype, device=L.device)
        return L, LN
