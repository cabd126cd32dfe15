"""Continuous-time control systems, xdot = f(x, u), as torch Modules.

Shapes: x (..., n), u (..., m) -> xdot (..., n); any number of leading batch dims,
including none.  Jacobians: f_x (..., n, n), f_u (..., n, m).
"""

from __future__ import annotations

from torch import Tensor, nn

from torch_ilqr.jacobians import autograd_jacobians


class ControlSystem(nn.Module):
    """Base class of every continuous-time system.

    Subclasses implement ``forward(x, u) -> xdot``.  A subclass that knows its Jacobians
    overrides ``jacobians`` and sets ``analytic_jacobians = True``; otherwise ``jacobians``
    differentiates ``forward`` with one vmapped ``torch.func.jacrev`` call over all leading
    dims.
    """

    analytic_jacobians: bool = False

    def __init__(self, state_dim: int, control_dim: int):
        super().__init__()
        if int(state_dim) < 1 or int(control_dim) < 1:
            raise ValueError(
                f"state_dim and control_dim must be >= 1, got {state_dim} and {control_dim}"
            )
        self.state_dim = int(state_dim)
        self.control_dim = int(control_dim)

    def forward(self, x: Tensor, u: Tensor) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """(f_x (..., n, n), f_u (..., n, m)) at every (x, u) pair of the leading dims."""
        return autograd_jacobians(self, x, u)

    def extra_repr(self) -> str:
        return f"state_dim={self.state_dim}, control_dim={self.control_dim}"
