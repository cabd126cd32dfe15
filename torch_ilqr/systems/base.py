"""Continuous-time control systems, xdot = f(x, u), as torch Modules.

Shapes: x (..., n), u (..., m) -> xdot (..., n); any number of leading batch dims,
including none.  Jacobians: f_x (..., n, n), f_u (..., n, m).
"""

from __future__ import annotations

import difflib
import warnings

from torch import Tensor, nn

from torch_ilqr._internal.jacobians import autograd_jacobians


class ControlSystem(nn.Module):
    """Base class of every continuous-time system.

    Subclasses implement ``forward(x, u) -> xdot``.  A subclass that knows its Jacobians
    overrides ``jacobians`` and sets ``analytic_jacobians = True``; otherwise ``jacobians``
    differentiates ``forward`` with one vmapped ``torch.func.jacrev`` call over all leading
    dims.
    """

    # fast paths ``DiscretizedSystem`` and the implicit gradients call directly (override them)
    analytic_jacobians: bool = False  # ``jacobians`` is exact and cheap: RK4 chains it
    quadratic_vector_field: bool = False  # f is a polynomial of degree <= 2 in (x, u)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        _warn_near_misses(cls)

    def descriptor_form(self):
        """The ``DescriptorQuadraticSystem`` that backward Euler steps in O(n), or None (the
        default: a dense system)."""
        return None

    def sparse_jacobians(self, x: Tensor, u: Tensor):
        """(pattern, f_x on it (..., nnz), f_u (..., n, m)) where f_x has a known sparsity
        pattern (explicit Euler then hands the compiled backward pass CSC Jacobians), or None
        (the default)."""
        return None

    def select(self, idx: Tensor) -> ControlSystem:
        """The system of batch members ``idx``: self (the default: one model shared by every
        member); a per-member system returns its members' models."""
        return self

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


CAPABILITIES = ("analytic_jacobians", "quadratic_vector_field", "descriptor_form",
                "sparse_jacobians", "select")


def _warn_near_misses(cls) -> None:
    """Warn where a subclass defines a name close to a capability's but not it (a typo would
    silently keep the default, e.g. ``sparse_jacobian``)."""
    for name in vars(cls):
        if name in CAPABILITIES or name.startswith("__"):
            continue
        close = difflib.get_close_matches(name, CAPABILITIES, n=1, cutoff=0.85)
        if close:
            warnings.warn(f"{cls.__name__}.{name} is not a ControlSystem capability; did you "
                          f"mean {close[0]!r}? (as spelled, the default is used)",
                          UserWarning, stacklevel=3)


class DescriptorModel(ControlSystem):
    """E xdot = f(x, u) with a sparse E, stepped without dense n x n matrices.

    Subclasses implement ``rhs(x, u)`` (..., n), ``apply_mass_inverse(v)`` (..., n),
    ``output(x)`` (..., p), ``backward_euler_newton(dt, batch)``,
    ``backward_euler_linearization(x_next, dt)`` and ``project(projection)``, and expose ``E``,
    ``A_sparse`` (scipy.sparse (n, n)), ``F`` (n, m) and ``C_matrix`` (None for C = I).
    """

    analytic_jacobians = True
    is_descriptor = True

    def descriptor_form(self) -> DescriptorModel:
        """The hook ``DiscretizedSystem`` looks for: the descriptor model to step (self)."""
        return self

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        """xdot = E⁻¹ rhs(x, u) (..., n)."""
        return self.apply_mass_inverse(self.rhs(x, u))
