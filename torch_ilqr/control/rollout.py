"""Closed-loop simulation of a time-varying affine feedback policy on any DiscreteDynamics.

The policy acts in its own coordinates z = observe(x) (a ROM's restriction Wᵀx, or x itself):

    u_k = ū_k + K_k (z_k − z̄_k),   x_{k+1} = F(x_k, u_k + w_k),

batched over disturbances: initial states x0 (B, n) and actuator noise w (B, N, m).
With K = None the policy is open loop, u_k = ū_k.  The plant ``F`` is any ``DiscreteDynamics``
(the full model, a ROM, a batch of perturbed models).
Shapes: B batch, N horizon, n plant state, r policy coordinates, m control.
Every result is batched: an unbatched input gives B = 1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from torch_ilqr._internal.validation import as_tensor, batch_inputs
from torch_ilqr.costs.quadratic import BLOCK_ENTRIES, QuadraticCost
from torch_ilqr.dynamics import DiscreteDynamics
from torch_ilqr.lq.riccati import backward_pass

Observe = Callable[[Tensor], Tensor]


def _batched(t: Tensor, name: str, tail: int, expected: str) -> Tensor:
    """``t`` with a leading batch dim: (…) of ``tail`` dims -> (1, …); (B, …) kept."""
    if t.ndim == tail:
        return t.unsqueeze(0)
    if t.ndim != tail + 1:
        raise ValueError(f"{name} must have shape {expected} or (B, {expected[1:]}, "
                         f"got {tuple(t.shape)}")
    return t


@dataclass(frozen=True)
class AffinePolicy:
    """u_k = ū_k + K_k (z_k − z̄_k) for k < N, in policy coordinates z (r of them).

    U: (B, N, m) nominal controls ū.  Z: (B, N+1, r) or (B, N, r) nominal coordinates z̄, or
    None for an open-loop policy.  K: (B, N, m, r) gains, or None (open loop).  B may be 1
    (shared by every member of a simulated batch); unbatched arrays get B = 1.
    """

    U: Tensor
    Z: Tensor | None = None
    K: Tensor | None = None

    def __post_init__(self):
        U = _batched(as_tensor(self.U, "U"), "U", 2, "(N, m)")
        object.__setattr__(self, "U", U)
        if (self.K is None) != (self.Z is None):
            raise ValueError("K and Z must be given together (feedback) or both be None "
                             "(open loop)")
        if self.K is None:
            return
        N, m = U.shape[1:]
        K = _batched(as_tensor(self.K, "K", dtype=U.dtype), "K", 3, "(N, m, r)")
        r = K.shape[-1]
        if K.shape[1:3] != (N, m):
            raise ValueError(f"K must have shape (B, {N}, {m}, r) to match U, got "
                             f"{tuple(K.shape)}")
        Z = _batched(as_tensor(self.Z, "Z", dtype=U.dtype), "Z", 2, "(N+1, r)")
        if Z.shape[1] not in (N, N + 1) or Z.shape[2] != r:
            raise ValueError(f"Z must have shape (B, {N + 1}, {r}) or (B, {N}, {r}) to match "
                             f"U and K, got {tuple(Z.shape)}")
        sizes = {t.shape[0] for t in (U, K, Z)} - {1}
        if len(sizes) > 1:
            raise ValueError(f"U, Z and K have different batch sizes {sorted(sizes)}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "Z", Z)

    @classmethod
    def from_trajectory(cls, dynamics: DiscreteDynamics, cost: QuadraticCost, X: Tensor,
                        U: Tensor) -> AffinePolicy:
        """Time-varying LQR about a trajectory: the gains K of one backward pass at (X, U).

        X (B, N+1, r), U (B, N, m) on ``dynamics``' coordinates (e.g. an iLQR solution);
        pass the trajectory the solver returned so that K is consistent with it.  The pass's
        feed-forward k (≈ 0 at a converged solution) is not applied.
        """
        X = _batched(as_tensor(X, "X"), "X", 2, "(N+1, r)")
        U = _batched(as_tensor(U, "U", dtype=X.dtype), "U", 2, "(N, m)")
        if X.shape[1] != U.shape[1] + 1:
            raise ValueError(f"X must have N+1 = {U.shape[1] + 1} steps to match U, got "
                             f"{tuple(X.shape)}")
        A, Bu = dynamics.linearize(X, U)
        return cls(U, X, backward_pass(A, Bu, X, U, cost.like(X)).K)

    @property
    def horizon(self) -> int:
        return self.U.shape[1]

    @property
    def is_open_loop(self) -> bool:
        return self.K is None

    def control(self, k: int, z: Tensor | None) -> Tensor:
        """u_k (B, m) at coordinates z (B, r); z is ignored (may be None) for open loop."""
        if self.K is None:
            return self.U[:, k]
        dz = (z - self.Z[:, k]).unsqueeze(-1)
        return self.U[:, k] + (self.K[:, k] @ dz).squeeze(-1)


@dataclass(frozen=True)
class Rollout:
    """A simulated batch: states X (B, N+1, n), applied controls U (B, N, m) (noise included),
    cost (B,) (``inf`` for a member whose state became non-finite; None without a cost),
    finite (B,) bool and blowup_step (B,) long (first k with a non-finite x_k; −1 if none)."""

    X: Tensor
    U: Tensor
    cost: Tensor | None
    finite: Tensor
    blowup_step: Tensor

    @classmethod
    def of(cls, X: Tensor, U: Tensor, cost: QuadraticCost | None = None) -> Rollout:
        """The Rollout of a trajectory X (B, N+1, n), U (B, N, m), with ``cost`` evaluated."""
        # (B, N+1), over blocks of steps: isfinite of a float tensor makes temporaries the
        # size of its input (at n = 10⁶, N = 500: 4 GB more at once)
        bad = torch.empty(X.shape[:-1], dtype=torch.bool, device=X.device)
        steps = max(1, BLOCK_ENTRIES // max(X.shape[0] * X.shape[-1], 1))
        for k in range(0, X.shape[1], steps):
            bad[:, k:k + steps] = ~torch.isfinite(X[:, k:k + steps]).all(-1)
        finite = ~bad.any(-1)
        first = torch.where(finite, torch.full_like(finite, -1, dtype=torch.long),
                            bad.to(torch.int8).argmax(-1))
        J = None
        if cost is not None:
            J = cost.like(X).evaluate(X, U)
            J = torch.where(finite & torch.isfinite(J), J, torch.full_like(J, float("inf")))
        return cls(X, U, J, finite, first)


def simulate(dynamics: DiscreteDynamics, x0, policy: AffinePolicy, *,
             observe: Observe | None = None, noise=None,
             cost: QuadraticCost | None = None) -> Rollout:
    """Run ``policy`` in closed loop on ``dynamics`` for policy.horizon steps.

    x0: (n,) or (B, n).  noise: None, (N, m) or (B, N, m), added to the commanded control
    (the plant receives and the cost charges u_k + w_k).  observe: z = observe(x), (B, n) ->
    (B, r), the policy's coordinates (default: z = x).  cost: evaluated on the result.
    Batch sizes of x0, policy and noise must be equal or 1.
    """
    N, m = policy.horizon, policy.U.shape[-1]
    if m != dynamics.control_dim:
        raise ValueError(f"policy has m = {m} controls but dynamics has "
                         f"m = {dynamics.control_dim}")
    sizes = {"policy": policy.U.shape[0]}
    if policy.K is not None:
        sizes["policy gains"] = policy.K.shape[0]
    batch = batch_inputs(x0, dynamics.state_dim, m=m, N=N, noise=noise, sizes=sizes)
    x0, noise, Bt, n = batch.x0, batch.noise, batch.size, dynamics.state_dim
    observe = (lambda x: x) if observe is None else observe
    X = x0.new_empty(Bt, N + 1, n)
    U = x0.new_empty(Bt, N, m)
    x = x0
    X[:, 0] = x
    history = dynamics.accepts_history  # implicit steps start better
    for k in range(N):
        u = policy.control(k, None if policy.is_open_loop else observe(x)).expand(Bt, m)
        if noise is not None:
            u = u + noise[:, k]
        if history:
            x = dynamics.step(x, u, previous=tuple(X[:, k - j] for j in range(1, min(k, 3) + 1)))
        else:
            x = dynamics.step(x, u)
        U[:, k] = u
        X[:, k + 1] = x
    return Rollout.of(X, U, cost)
