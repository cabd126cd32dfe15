"""Receding-horizon control (MPC) around ``ILQR``: re-solve every M steps from the measured
state, warm-started from the previous plan shifted by M steps.

At plant step j = 0, M, 2M, … the controller observes z_j = observe(x_j) (a ROM's Wᵀx_j),
solves the window j … j+h−1 (h = N − j, or min(horizon, N − j)) with its own model and cost,
and applies the plan's first M controls, open loop or through the plan's time-varying LQR
gains.  With M = N it is one open-loop solve.
Shapes: B batch, N task length, n plant state, r model state, m control, S re-solves.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from torch_ilqr._internal.validation import batch_inputs
from torch_ilqr.control.rollout import AffinePolicy, Observe, Rollout, simulate
from torch_ilqr.costs.quadratic import QuadraticCost
from torch_ilqr.dynamics import DiscreteDynamics
from torch_ilqr.solvers.ilqr import ILQR

PADS = ("hold", "zero")


@dataclass(frozen=True)
class MPCResult:
    """rollout: the closed loop on the plant (X (B, N+1, n), applied U (B, N, m), cost (B,)).

    solve_steps: the plant step of each re-solve (S,).  solve_times (S,): seconds per re-solve
    (the whole batch; the gains' backward pass included when ``feedback``).
    iterations, status (S, B): iLQR's per member.  predicted_cost (S, B): each plan's cost on
    the controller's model.
    """

    rollout: Rollout
    solve_steps: Tensor
    solve_times: Tensor
    iterations: Tensor
    status: Tensor
    predicted_cost: Tensor

    @property
    def cost(self) -> Tensor | None:
        return self.rollout.cost


class MPC:
    """Receding-horizon iLQR.

    solver: an ``ILQR`` on the controller's model (its cost is used for every window).
    interval: M >= 1, plant steps between re-solves.  horizon: window length (>= M), or None
    for a shrinking window to the end of the task (the task's own terminal cost).
    observe: plant state -> model state, (B, n) -> (B, r) (default identity).
    feedback: apply u = ū + K (z − z̄) with the plan's LQR gains between re-solves instead of
    the plan's controls.  pad: how a fixed-length window's shifted warm start is extended,
    "hold" (repeat its last control) or "zero".  resolve_max_iter: cap on the iterations of
    every re-solve after the first (1: one Gauss-Newton step per re-solve, a "real-time
    iteration"); None keeps the solver's max_iter.  The first solve is the solver's own.
    """

    def __init__(self, solver: ILQR, interval: int, *, horizon: int | None = None,
                 observe: Observe | None = None, feedback: bool = False, pad: str = "hold",
                 resolve_max_iter: int | None = None):
        if not isinstance(solver, ILQR):
            raise ValueError(f"solver must be an ILQR, got {type(solver).__name__}")
        if isinstance(interval, bool) or int(interval) != interval or interval < 1:
            raise ValueError(f"interval must be an integer >= 1, got {interval!r}")
        if horizon is not None and (int(horizon) != horizon or horizon < interval):
            raise ValueError(f"horizon must be None or an integer >= interval = {interval}, "
                             f"got {horizon!r}")
        if pad not in PADS:
            raise ValueError(f"pad must be one of {PADS}, got {pad!r}")
        if resolve_max_iter is not None and (isinstance(resolve_max_iter, bool)
                                             or int(resolve_max_iter) != resolve_max_iter
                                             or resolve_max_iter < 1):
            raise ValueError(f"resolve_max_iter must be None or an integer >= 1, got "
                             f"{resolve_max_iter!r}")
        self.solver = solver
        self.resolver = solver
        if resolve_max_iter is not None:
            self.resolver = copy.copy(solver)
            self.resolver.max_iter = int(resolve_max_iter)
        self.interval = int(interval)
        self.horizon = None if horizon is None else int(horizon)
        self.observe = (lambda x: x) if observe is None else observe
        self.feedback = bool(feedback)
        self.pad = pad

    def _window(self, j: int, N: int) -> int:
        return N - j if self.horizon is None else min(self.horizon, N - j)

    def _shift(self, U: Tensor, M: int, h: int) -> Tensor:
        """The plan U (B, h', m) without its first M steps, cut or extended to length h by
        holding U's last control or by zeros (the shifted plan may be empty when M = h')."""
        shifted = U[:, M: M + h]
        if shifted.shape[1] == h:
            return shifted
        tail = U[:, -1:] if self.pad == "hold" else torch.zeros_like(U[:, -1:])
        return torch.cat([shifted, tail.expand(-1, h - shifted.shape[1], -1)], dim=1)

    def _shift_states(self, X: Tensor, M: int, plan: Tensor) -> Tensor:
        """The plan's states X (B, h'+1, n) from step M on, extended to the shifted plan's
        h + 1 steps by simulating its padded controls (plan (B, h, m)): the time-parallel
        resolver's first state trajectory, without defects when nothing disturbed the plant."""
        states = list(X[:, M: M + plan.shape[1] + 1].unbind(1))
        while len(states) < plan.shape[1] + 1:
            states.append(self.resolver.dynamics.step(states[-1], plan[:, len(states) - 1]))
        return torch.stack(states, dim=1)

    def run(self, plant: DiscreteDynamics, x0, U0, *, noise=None,
            cost: QuadraticCost | None = None) -> MPCResult:
        """Control ``plant`` from x0 (n,) or (B, n) for N = U0.shape[-2] steps.

        U0: (N, m) or (B, N, m), the first window's initial guess (its first h steps).
        noise: None, (N, m) or (B, N, m) actuator noise (see ``simulate``).  cost: the task's
        cost, evaluated on the plant's closed-loop trajectory.
        """
        n, m = plant.state_dim, self.solver.dynamics.control_dim
        batch = batch_inputs(x0, n, U0=U0, m=m, noise=noise)
        x, plan, noise = batch.x0, batch.U0, batch.noise
        N = plan.shape[1]
        plan = plan[:, : self._window(0, N)]
        Xs, Us = [x.unsqueeze(1)], []
        states = None  # the time-parallel resolver's warm-started state trajectory
        steps, times, iters, status, predicted = [], [], [], [], []
        for j in range(0, N, self.interval):
            z = self.observe(x)
            z = torch.where(torch.isfinite(z).all(-1, keepdim=True), z, torch.zeros_like(z))
            start = time.perf_counter()
            res = (self.solver.solve(z, plan) if j == 0
                   else self.resolver.solve(z, plan, X0=states))
            M = min(self.interval, N - j)
            if self.feedback:
                policy = AffinePolicy.from_trajectory(self.solver.dynamics, self.solver.cost,
                                                      res.X, res.U)
                policy = AffinePolicy(policy.U[:, :M], policy.Z[:, : M + 1], policy.K[:, :M])
            else:
                policy = AffinePolicy(res.U[:, :M])
            times.append(time.perf_counter() - start)
            steps.append(j)
            iters.append(res.iterations)
            status.append(res.status)
            predicted.append(res.cost)
            w = None if noise is None else noise[..., j: j + M, :]
            seg = simulate(plant, x, policy, observe=self.observe, noise=w)
            Xs.append(seg.X[:, 1:])
            Us.append(seg.U)
            x = seg.X[:, -1]
            if j + M < N:
                plan = self._shift(res.U, M, self._window(j + M, N))
                if self.resolver.time_parallel is not None:
                    states = self._shift_states(res.X, M, plan)
        rollout = Rollout.of(torch.cat(Xs, dim=1), torch.cat(Us, dim=1), cost)
        return MPCResult(rollout, torch.tensor(steps),
                         torch.tensor(times, dtype=torch.float64), torch.stack(iters),
                         torch.stack(status), torch.stack(predicted))
