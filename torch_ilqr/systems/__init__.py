"""Continuous-time systems (``forward(x, u) -> xdot``) and the discrete toy maps of Sec. 2.4."""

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
from torch_ilqr.systems.toys import LinearStateQuadraticControl, QuadraticStateLinearControl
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
