"""torch_ilqr: batched iterative LQR with balanced-truncation model reduction."""

from torch_ilqr import problems, problems_fem, reduction, systems
from torch_ilqr.control import disturbances as disturbances
from torch_ilqr.control.coarse_to_fine import (
    CoarseToFineResult,
    coarse_to_fine,
    interpolate_controls,
)
from torch_ilqr.control.mpc import MPC, MPCResult
from torch_ilqr.control.multistart import multistart
from torch_ilqr.control.rollout import AffinePolicy, Rollout, simulate
from torch_ilqr.costs.autodiff import AutodiffCost
from torch_ilqr.costs.quadratic import QuadraticCost
from torch_ilqr.dynamics import DiscreteDynamics, discretize
from torch_ilqr.lq.box_qp import BoxQPResult, box_qp
from torch_ilqr.lq.riccati import LQRSolution, backward_pass, lqr, riccati_step
from torch_ilqr.lq.scan import affine_scan, associative_scan
from torch_ilqr.solvers import implicit as implicit
from torch_ilqr.solvers.constrained import ConstrainedILQR, ConstrainedResult
from torch_ilqr.solvers.ilqr import ILQR, forward_pass
from torch_ilqr.solvers.result import ILQRResult, Status
from torch_ilqr.solvers.time_parallel import TimeParallel

__all__ = [
    "ILQR",
    "AutodiffCost",
    "BoxQPResult",
    "ConstrainedILQR",
    "ConstrainedResult",
    "box_qp",
    "MPC",
    "AffinePolicy",
    "CoarseToFineResult",
    "MPCResult",
    "Rollout",
    "coarse_to_fine",
    "interpolate_controls",
    "simulate",
    "DiscreteDynamics",
    "ILQRResult",
    "LQRSolution",
    "QuadraticCost",
    "Status",
    "TimeParallel",
    "affine_scan",
    "associative_scan",
    "backward_pass",
    "discretize",
    "disturbances",
    "forward_pass",
    "implicit",
    "lq",
    "lqr",
    "multistart",
    "problems",
    "problems_fem",
    "reduction",
    "riccati_step",
    "systems",
]
__version__ = "0.1.0"

import sys as _sys  # noqa: E402

from torch_ilqr import lq  # noqa: E402  (the kernels tier: ti.lq.*)
from torch_ilqr._internal.moved import keep_old_module_paths as _keep  # noqa: E402

_keep(_sys.modules[__name__])
