"""The result of a balancing reduction: a Petrov-Galerkin projection and its singular values.

Shapes: n full order, r reduced order, q <= n the largest order available.
The ROM of ``x' = A x + B u, y = C x`` is ``(W^T A V, W^T B, C V)``; ``x ~ V x_r``.

Descriptor systems ``E x' = A x + B u`` (the low-rank methods, ``E`` set): ``W^T E V = I`` and the
ROM is again ``(W^T A V, W^T B, C V)``. For the equivalent explicit system
``x' = E^-1 A x + E^-1 B u`` the same reduction has test basis ``E^T W``: ``Projection.explicit()``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse

from torch_ilqr._internal.validation import warn_at_caller
from torch_ilqr.reduction._checks import as_matrix, check_order

KINDS = ("bt", "lqgbt", "pod", "qbbt")
BOUNDED_KINDS = ("bt", "lqgbt")  # the kinds with an a-priori error bound


class ReductionWarning(UserWarning):
    """A reduction went ahead with a change the caller should know of (e.g. a capped order)."""


@dataclass(frozen=True, eq=False)
class Projection:
    """Trial and test bases of a balanced truncation (``W.T @ V = I``, or ``W.T @ E @ V = I``).

    Attributes
    ----------
    V, W : (n, r)
        Trial and test bases. The first ``num_exact`` columns span the marginal/unstable
        invariant subspace kept exactly (BT only); the rest are balanced directions.
    singular_values : (n,)
        All Hankel singular values (``kind="bt"``) or LQG characteristic values
        (``kind="lqgbt"``), descending; ``inf`` for the modes kept exactly, 0 past the ranks
        of the Gramian factors. Low-rank reductions report only the computed values
        (``num_exact`` + the rank of ``Lo^T E Rc``), not padded to n.
    kind : {"bt", "lqgbt", "pod", "qbbt"}
        Decides the error bound (BT, LQG-BT only). "pod": ``singular_values`` are the POD
        singular values (``captured_energy``); "qbbt": the singular values of the truncated
        quadratic-bilinear Gramians (``quadratic_balanced_truncation``).
    num_exact : int
        Number of marginal/unstable modes kept exactly (always 0 for LQG-BT).
    exact_eigenvalues : (num_exact,) complex
        The eigenvalues of A in that subspace.
    gramian_ranks : (int, int)
        Numerical ranks of the controllability/observability (or filter/control Riccati)
        factors of the balanced part.
    E : (n, n) array or scipy.sparse matrix, optional
        Mass matrix of a descriptor system ``E x' = A x + B u``; None means the identity.
    solver_info : dict, optional
        Low-rank reductions: iteration counts and final residuals of the two factor solves.
    """

    V: np.ndarray
    W: np.ndarray
    singular_values: np.ndarray
    kind: str
    num_exact: int = 0
    exact_eigenvalues: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    gramian_ranks: tuple[int, int] = (0, 0)
    # (n, q) bases for every available order, already scaled by sigma^(-1/2): truncate() slices.
    _right: np.ndarray = field(default=None, repr=False)
    _left: np.ndarray = field(default=None, repr=False)
    E: object = field(default=None, repr=False)
    solver_info: dict | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if self.V.shape != self.W.shape or self.V.ndim != 2:
            raise ValueError(f"V and W must both be (n, r), got {self.V.shape} and {self.W.shape}")

    @property
    def order(self) -> int:
        """r, the reduced order."""
        return self.V.shape[1]

    @property
    def max_order(self) -> int:
        """q, the largest order available: ``num_exact`` + numerical rank of the balanced part."""
        return self.V.shape[1] if self._right is None else self._right.shape[1]

    def error_bound(self, r: int | None = None) -> float:
        """Bound on the error of the order-r ROM (default: this order).

        BT: ``||G - G_r||_Hinf <= 2 sum_{i>r} sigma_i``. LQG-BT: ``2 sum_{i>r} sigma_i /
        sqrt(1 + sigma_i^2)`` (gap-metric bound of the normalized coprime factors).
        ``inf`` when r drops a mode kept exactly.
        """
        if self.kind not in BOUNDED_KINDS:
            raise ValueError(f"kind {self.kind!r} has no a-priori error bound "
                             f"(only {BOUNDED_KINDS} do)")
        r = self.order if r is None else r
        if r < self.num_exact:
            return float("inf")
        tail = self.singular_values[r:]
        if self.kind == "lqgbt":
            tail = tail / np.sqrt(1.0 + tail**2)
        return 2.0 * float(tail.sum())

    def captured_energy(self, r: int | None = None) -> float:
        """POD only: the fraction ``sum_{i<=r} sigma_i^2 / sum_i sigma_i^2`` of the snapshot
        energy (E-norm) that the first r modes capture (default: this order)."""
        if self.kind != "pod":
            raise ValueError(f"captured_energy is for kind 'pod', not {self.kind!r}")
        r = self.order if r is None else r
        energy = self.singular_values**2
        return float(energy[:r].sum() / energy.sum())

    def truncate(self, r: int) -> Projection:
        """The same balancing at order r, reusing the SVD (O(n r^2)).

        ``num_exact <= r <= n``; an r above ``max_order`` is capped with a ReductionWarning.
        """
        r = check_order(r, self.singular_values.shape[0])
        if r < self.num_exact:
            raise ValueError(
                f"order must be >= num_exact = {self.num_exact} (the marginal/unstable modes "
                f"{np.round(self.exact_eigenvalues, 6)} are kept exactly), got {r}"
            )
        if self._right is None:
            raise ValueError("this Projection carries no bases for other orders")
        q = self._right.shape[1]
        if r > q:
            warn_at_caller(
                f"order {r} exceeds the numerical rank {q} of the {self.kind} balancing "
                f"(Gramian factor ranks {self.gramian_ranks}); using order {q}",
                ReductionWarning)
            r = q
        V, W = self._right[:, :r], self._left[:, :r]
        # Re-biorthogonalize: same subspaces, W^T E V = I to rounding however small sigma_r is.
        EV = V if self.E is None else self.E @ V
        W = np.linalg.solve(W.T @ EV, W.T).T
        return Projection(
            V, W, self.singular_values, self.kind, self.num_exact, self.exact_eigenvalues,
            self.gramian_ranks, self._right, self._left, self.E, self.solver_info,
        )

    def explicit(self) -> Projection:
        """The projection for ``x' = E^-1 A x + E^-1 B u``: test bases ``E^T W``, ``E`` None.

        Both give the same ROM: ``(E^T W)^T (E^-1 A) V = W^T A V``. Returns self when E is None.
        """
        if self.E is None:
            return self
        ET = self.E.T
        return Projection(
            self.V, np.asarray(ET @ self.W), self.singular_values, self.kind, self.num_exact,
            self.exact_eigenvalues, self.gramian_ranks, self._right,
            None if self._left is None else np.asarray(ET @ self._left),
            solver_info=self.solver_info,
        )

    def reduce(self, A, B, C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(W^T A V, W^T B, C V)``: (r, r), (r, m), (p, r). A may be scipy.sparse (n, n)."""
        if scipy.sparse.issparse(A):
            Ar = self.W.T @ np.asarray(A @ self.V)
        else:
            Ar = self.W.T @ as_matrix(A, "A") @ self.V
        B, C = as_matrix(B, "B"), as_matrix(C, "C")
        return Ar, self.W.T @ B, C @ self.V
