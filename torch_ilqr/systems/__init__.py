"""Continuous-time systems (``forward(x, u) -> xdot``) and the discrete toy maps of Sec. 2.4."""

from torch_ilqr.systems.base import ControlSystem, autograd_jacobians
from torch_ilqr.systems.burgers import Burgers
from torch_ilqr.systems.quadratic import (
    DenseQuadraticTerm,
    PeriodicStencilTerm,
    QuadraticSystem,
    QuadraticTerm,
    ReducedQuadraticSystem,
)

__all__ = ["ControlSystem", "autograd_jacobians"]
__all__ += ["QuadraticSystem", "ReducedQuadraticSystem", "QuadraticTerm", "DenseQuadraticTerm"]
__all__ += ["PeriodicStencilTerm", "Burgers"]
