"""iLQR's line-search options: the step sizes tried, the sufficient-decrease test and the
schedule of the regularization shift on Q_uu (``ILQR(..., line_search=LineSearch(...))``)."""

from __future__ import annotations

import dataclasses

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
