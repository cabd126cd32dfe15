"""Low-rank Lyapunov (LR-ADI) and Riccati (RADI) solvers for large sparse descriptor systems.

Shapes: n state, m input, p output, k factor columns; float64 throughout. A, E are scipy.sparse
matrices or dense arrays (n, n); E None is the identity. Each solver returns a real factor Z
(n, k) with ``X ~ Z Z^T``; no n x n matrix is ever formed.

Both solvers work on one "F-form" with F = A, G = E (or F = A^T, G = E^T for the transposed
equations)::

    Lyapunov:  F X G^T + G X F^T + H H^T = 0
    Riccati:   F X G^T + G X F^T - G X Q Q^T X G^T + H H^T = 0

* LR-ADI in the residual-factor form of Benner, Kuerschner & Saak (2013): ``W_0 = H``,
  ``V = (F + p G)^-1 W``, ``W <- W - 2 Re(p) G V'``; the residual is ``W W^T``, so the stopping
  test ``||W^T W||_2 / ||H^T H||_2 <= tol`` costs O(n k). A complex conjugate pair ``p, conj p``
  takes one complex solve and produces two real blocks (their "double step").
* RADI (Benner, Bujanovic, Kuerschner & Saak 2018): ``V = sqrt(-2 Re s) (F - K Q^T + s G)^-1 R``,
  ``Y = I - (V^H Q)(V^H Q)^H / (2 Re s)``, ``X += V Y^-1 V^H``, ``R += sqrt(-2 Re s) G V Y^-1``,
  ``K += G V Y^-1 (V^H Q)``; the Riccati residual is ``R R^T``. The solve with the low-rank
  update ``- K Q^T`` goes through Sherman-Morrison-Woodbury on one factorization of ``F + s G``.
  A complex shift is followed by its conjugate (two complex solves); afterwards R, K and the
  increment of X are real, and ``[Re Zc, Im Zc]`` is a real factor of it.

Shifted solves (``_ShiftedSolver``): one sparse LU (``splu``) per shift, or, for a cyclic
tridiagonal pencil (the periodic 1-D FE models), the cyclic solver of ``systems.cyclic`` (a
Sherman-Morrison corner split over LAPACK's ``gttrf``/``gttrs``, or its compiled Thomas
kernel): O(n k) per shift.

Shifts. LR-ADI: "projection" shifts (default; as in M-M.E.S.S. and pyMOR): the stable Ritz values
of the pencil projected onto the span of the latest factor block, recomputed whenever the last
batch is used up; the first batch comes from the span of H. They adapt to the part of the
spectrum the residual still lives on and need no Arnoldi runs with E^-1 A and its inverse, which
for a singular A (the Burgers mean mode) would not even exist; so Penzl's heuristic is not
implemented. Explicit shifts (an array, cycled) can be passed instead. RADI: "residual
Hamiltonian" shifts (the RADI paper, Sec. 4.4): the Hamiltonian of the residual equation,
projected onto the latest blocks, and its stable eigenvalue whose eigenvector has the largest
X-part, one per step. They are closed-loop eigenvalue estimates, hence stable also for a
marginal or unstable A.
"""

# The solvers live in factors, shifted_solves, lr_adi and radi; this module keeps their names.
from torch_ilqr.reduction.factors import (  # noqa: F401
    _CHUNK_ROWS,
    _EPS,
    LowRankFactor,
    _columns,
    _compress_blocks,
    _count,
    _gram_eigh,
    _gram_norm,
    _row_products,
    _rows,
    as_sparse_square,
    compress_columns,
    orthonormal_basis,
    pencil,
)
from torch_ilqr.reduction.lr_adi import (  # noqa: F401
    _adi,
    _adi_step,
    _AdiRun,
    _assemble,
    _ShiftSchedule,
    _small_norm,
    gramian_factors_lr_adi,
    lyapunov_lr_adi,
    lyapunov_residual_norm,
)
from torch_ilqr.reduction.radi import (  # noqa: F401
    _hamiltonian_shift,
    _radi_step,
    _riccati_forms,
    riccati_lr_radi,
    riccati_residual_norm,
)
from torch_ilqr.reduction.shifted_solves import (  # noqa: F401
    SpectralProjector,
    _cyclic_diagonals,
    _CyclicTridiagonalSolver,
    _deflation,
    _real_block,
    _ritz_shifts,
    _ShiftedSolver,
)
