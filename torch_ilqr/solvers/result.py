"""What an iLQR solve returns: trajectories, gains, and a status per batch member."""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields

from torch import Tensor


class Status(enum.IntEnum):
    """Why a member stopped. ``message`` says what to do about it."""

    RUNNING = -1
    CONVERGED = 0
    MAX_ITER = 1
    DIVERGED = 2
    LINE_SEARCH_FAILED = 3
    NOT_POSITIVE_DEFINITE = 4
    CONSTRAINT_VIOLATION = 5

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    Status.RUNNING: "still iterating",
    Status.CONVERGED: "|J_old - J| / J_old <= tol (thesis, Alg. 1)",
    Status.MAX_ITER: "reached max_iter before the stopping rule held; increase max_iter, or "
    "for a cost whose curvature fades (Huber, smooth |u|, barriers) use line_search=True, "
    "step_control='proximal'",
    Status.DIVERGED: "the rollout became non-finite; the last finite iterate is returned. "
    "Try line_search=True, regularization > 0, or a smaller step dt",
    Status.LINE_SEARCH_FAILED: "no step size decreased the cost even at the largest "
    "regularization; the iterate may be a non-smooth point or the model is badly scaled",
    Status.NOT_POSITIVE_DEFINITE: "Q_uu = R + BᵀSB was not positive definite; "
    "use line_search=True (it raises the regularization)",
    Status.CONSTRAINT_VIOLATION: "the augmented Lagrangian loop ended (max_outer or "
    "penalty_max) with constraints violated by more than constraint_tol",
}


@dataclass(frozen=True)
class ILQRResult:
    """Batched iLQR solution (the batch dim B is absent for an unbatched solve).

    The policy of the last backward pass is u = U_prev + k + K (x − X_prev) about the
    trajectory that pass was linearized at; at convergence that is the returned trajectory up
    to the tolerance.
    """

    X: Tensor             # (B, N+1, n) state trajectory
    U: Tensor             # (B, N, m)   controls
    cost: Tensor          # (B,)        J of eq. (2.2)
    iterations: Tensor    # (B,)        backward/forward passes done (thesis's l)
    converged: Tensor     # (B,) bool
    cost_history: Tensor  # (iters+1, B) row 0: initial guess; a stopped member repeats its cost
    K: Tensor             # (B, N, m, n) feedback gains of the last backward pass
    k: Tensor             # (B, N, m)    feed-forward terms of the last backward pass
    status: Tensor        # (B,) int, values of Status
    wall_time: float = 0.0
    mode: str = "sequential"  # the mode that solved it: "sequential" or "time-parallel"

    def ok(self) -> Tensor:
        """(B,) bool: converged by the stopping rule."""
        return self.status == int(Status.CONVERGED)

    def statuses(self) -> list[Status]:
        return [Status(int(s)) for s in self.status.reshape(-1).tolist()]

    def summary(self) -> str:
        counts: dict[Status, int] = {}
        for s in self.statuses():
            counts[s] = counts.get(s, 0) + 1
        parts = ", ".join(f"{c} {s.name.lower()}" for s, c in counts.items())
        return f"iLQR: {parts}; cost min {float(self.cost.detach().min()):.6g}"

    def member(self, i: int) -> ILQRResult:
        """Member i as an unbatched result."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "cost_history":
                v = v[:, i]
            elif isinstance(v, Tensor):
                v = v[i]
            out[f.name] = v
        return ILQRResult(**out)

    def squeeze_batch(self) -> ILQRResult:
        """Drop the batch dim of a one-member result (the unbatched form)."""
        return self.member(0)
