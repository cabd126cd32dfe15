"""Stage and terminal costs: ``QuadraticCost`` (``quadratic``) and ``AutodiffCost``
(``autodiff``).  A new cost goes here."""

from torch_ilqr.costs.autodiff import AutodiffCost
from torch_ilqr.costs.quadratic import QuadraticCost

__all__ = ["AutodiffCost", "QuadraticCost"]
