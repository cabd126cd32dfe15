"""The LQ subproblem of an iLQR iteration and its kernels: the Riccati step and sweeps
(``riccati``), box-constrained QPs (``box_qp``, ``parallel_box``), associative scans
(``scan``), the parallel-in-time LQ solve (``parallel``), the adjoint LQ of implicit
gradients (``adjoint``) and the numba kernels (``compiled``).  A new LQ method goes here."""

from torch_ilqr.lq.box_qp import BoxQPResult, box_qp
from torch_ilqr.lq.riccati import LQRSolution, backward_pass, lqr, riccati_step
from torch_ilqr.lq.scan import affine_scan, associative_scan

__all__ = ["BoxQPResult", "LQRSolution", "affine_scan", "associative_scan", "backward_pass",
           "box_qp", "lqr", "riccati_step"]
