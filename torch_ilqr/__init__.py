"""torch_ilqr: batched iterative LQR with balanced-truncation model reduction."""

from torch_ilqr import disturbances, implicit, problems, problems_fem, reduction, systems
from torch_ilqr.autodiff_cost import AutodiffCost
from torch_ilqr.box_qp import BoxQPResult, box_qp
from torch_ilqr.coarse_to_fine import CoarseToFineResult, coarse_to_fine, interpolate_controls
from torch_ilqr.constrained import ConstrainedILQR, ConstrainedResult
from torch_ilqr.cost import QuadraticCost
from torch_ilqr.dynamics import DiscreteDynamics, discretize
from torch_ilqr.lqr import LQRSolution, backward_pass, lqr, riccati_step
from torch_ilqr.mpc import MPC, MPCResult
from torch_ilqr.multistart import multistart
from torch_ilqr.result import ILQRResult, Status
from torch_ilqr.rollout import AffinePolicy, Rollout, simulate
from torch_ilqr.scan import affine_scan, associative_scan
from torch_ilqr.solver import ILQR, forward_pass
from torch_ilqr.time_parallel import TimeParallel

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
    "lqr",
    "multistart",
    "problems",
    "problems_fem",
    "reduction",
    "riccati_step",
    "systems",
]
__version__ = "0.1.0"
