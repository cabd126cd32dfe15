"""What the backward pass needs of a cost that is not a ``QuadraticCost``."""

from __future__ import annotations

from torch import Tensor


class StageModels:
    """A cost that the backward pass sees through quadratic models of its stages (a declared
    extension point: ``AutodiffCost``, the solver's proximal wrapper, or a user's own cost).

    ``quadratize(X (B, N+1, n), U (B, N, m))`` returns, on the half-cost scale, the stage
    models L (B, N, 1+n+m, 1+n+m) = [[0, gᵀ], [g, H]] of ℓ/2 at (x_k, u_k) and the terminal
    model (B, 1+n, 1+n) of φ/2.
    """

    def quadratize(self, X: Tensor, U: Tensor) -> tuple[Tensor, Tensor]:
        raise NotImplementedError(f"{type(self).__name__} must implement quadratize(X, U)")
