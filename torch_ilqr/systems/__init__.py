"""Continuous-time systems (``forward(x, u) -> xdot``) and the discrete toy maps of Sec. 2.4."""

from torch_ilqr.systems.base import ControlSystem, autograd_jacobians

__all__ = ["ControlSystem", "autograd_jacobians"]
