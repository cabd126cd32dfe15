"""Continuous-time systems (``forward(x, u) -> xdot``).  A new model goes here.

The discrete toy maps of Sec. 2.4 live in ``torch_ilqr.dynamics.toys`` (still reachable here
by their names)."""

from torch_ilqr.systems.base import ControlSystem, autograd_jacobians
from torch_ilqr.systems.burgers import Burgers
from torch_ilqr.systems.pendulum import InvertedPendulum
from torch_ilqr.systems.quadratic import (
    DenseQuadraticTerm,
    PeriodicStencilTerm,
    QuadraticSystem,
    QuadraticTerm,
    ReducedQuadraticSystem,
    SparseQuadraticTerm,
)
from torch_ilqr.systems.sparse_quadratic import DescriptorModel, SparseQuadraticSystem
from torch_ilqr.systems.stacked import StackedQuadraticSystem
from torch_ilqr.systems.two_link_arm import TwoLinkArm
from torch_ilqr.systems.viscosity import ViscosityBatch

__all__ = [
    "Burgers",
    "ControlSystem",
    "DenseQuadraticTerm",
    "DescriptorModel",
    "InvertedPendulum",
    "LinearStateQuadraticControl",
    "PeriodicStencilTerm",
    "QuadraticStateLinearControl",
    "QuadraticSystem",
    "QuadraticTerm",
    "SparseQuadraticSystem",
    "SparseQuadraticTerm",
    "StackedQuadraticSystem",
    "ReducedQuadraticSystem",
    "TwoLinkArm",
    "ViscosityBatch",
    "autograd_jacobians",
]


def __getattr__(name):  # the discrete toys, without a systems -> dynamics import at load
    if name in ("LinearStateQuadraticControl", "QuadraticStateLinearControl"):
        from torch_ilqr.dynamics import toys

        return getattr(toys, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
