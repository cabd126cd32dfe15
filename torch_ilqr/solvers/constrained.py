"""State and path constraints by an augmented Lagrangian loop around iLQR (as ALTRO and
trajax's ``constrained_ilqr``), batched over members.

    minimize J(X, U)  s.t.  g(x_k, u_k) <= 0 (k < N, p of them),  h(x_N) = 0 (q of them)

Each outer iteration solves, warm-started, the unconstrained problem with the augmented cost

    J + Σ_k (1 / 2ρ) (|max(0, λ_k + ρ g_k)|² − |λ_k|²) + νᵀh + (ρ / 2) |h|²,

then updates λ_k ← max(0, λ_k + ρ g_k), ν ← ν + ρ h and ρ ← min(factor · ρ, penalty_max),
member by member, until max(max g, |h|) <= constraint_tol.  Control bounds stay with the
inner solver's box QP (``u_lower``, ``u_upper``).
Shapes: g(x (..., n), u (..., m)) -> (..., p); h(x (..., n)) -> (..., q).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor

from torch_ilqr._internal.validation import batch_inputs
from torch_ilqr.costs.autodiff import AutodiffCost
from torch_ilqr.costs.quadratic import QuadraticCost
from torch_ilqr.solvers.ilqr import ILQR
from torch_ilqr.solvers.result import ILQRResult, Status


@dataclass(frozen=True)
class ConstrainedResult:
    """The outer loop's answer (batch dim absent for an unbatched solve).

    ``result``: the last inner ILQRResult per member, its ``cost`` the original J (not the
    augmented one); ``status``: CONVERGED when the inner solve converged and the constraints
    hold to ``constraint_tol``, CONSTRAINT_VIOLATION when they do not, else the inner status.
    """

    result: ILQRResult
    violation: Tensor          # (B,) max(max_k max g, max |h|) at the solution
    status: Tensor             # (B,) int, values of Status
    path_multipliers: Tensor   # (B, N, p) λ
    terminal_multipliers: Tensor  # (B, q) ν
    penalty: Tensor            # (B,) ρ
    outer_iterations: Tensor   # (B,)

    @property
    def X(self) -> Tensor:
        return self.result.X

    @property
    def U(self) -> Tensor:
        return self.result.U

    @property
    def cost(self) -> Tensor:
        return self.result.cost

    def constraints_met(self) -> Tensor:
        """(B,) bool: the constraints hold to tolerance and the inner solve converged."""
        return self.status == int(Status.CONVERGED)


def _no_path(x, u):
    return x[..., :0]


def _no_terminal(x):
    return x[..., :0]


class ConstrainedILQR:
    """Augmented-Lagrangian iLQR: ``solve(x0, U0)`` -> ``ConstrainedResult``.

    cost: an ``AutodiffCost`` without parameters, or a dense shared ``QuadraticCost``.
    path_constraint g(x, u) <= 0, terminal_constraint h(x_N) = 0 (either may be None).
    ``options`` go to each inner ``ILQR`` (``line_search`` defaults to True; ``u_lower``,
    ``u_upper`` bound the controls).
    """

    def __init__(self, dynamics, cost, *, path_constraint=None, terminal_constraint=None,
                 constraint_tol: float = 1e-6, max_outer: int = 30, penalty: float = 1.0,
                 penalty_factor: float = 10.0, penalty_max: float = 1e8, **options):
        if isinstance(cost, QuadraticCost):
            cost = AutodiffCost.from_quadratic(cost)
        if not isinstance(cost, AutodiffCost) or cost.batch_size is not None:
            raise ValueError("cost must be a QuadraticCost or an AutodiffCost without params")
        if path_constraint is None and terminal_constraint is None:
            raise ValueError("give path_constraint and/or terminal_constraint (or use ILQR)")
        for value, name in ((constraint_tol, "constraint_tol"), (penalty, "penalty"),
                            (penalty_max, "penalty_max")):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if not penalty_factor > 1:
            raise ValueError(f"penalty_factor must be > 1, got {penalty_factor}")
        if int(max_outer) < 1:
            raise ValueError(f"max_outer must be >= 1, got {max_outer}")
        self.dynamics, self.cost = dynamics, cost
        self.g = path_constraint or _no_path
        self.h = terminal_constraint or _no_terminal
        self.constraint_tol, self.max_outer = float(constraint_tol), int(max_outer)
        self.penalty, self.penalty_factor = float(penalty), float(penalty_factor)
        self.penalty_max = float(penalty_max)
        self.options = {"line_search": True, **options}
        ILQR(dynamics, cost, **self.options)  # checks the options once

    def _augmented(self, lam: Tensor, rho: Tensor, nu: Tensor) -> AutodiffCost:
        ell, phi, g, h = self.cost.running_cost, self.cost.terminal_cost, self.g, self.h

        def running(x, u, lam, rho):
            r = rho.unsqueeze(-1)
            shifted = torch.clamp(lam + r * g(x, u), min=0.0)
            return ell(x, u) + ((shifted * shifted - lam * lam) / (2.0 * r)).sum(-1)

        def terminal(x, nu, rho):
            hx = h(x)
            return phi(x) + (nu * hx).sum(-1) + 0.5 * rho * (hx * hx).sum(-1)
        N = lam.shape[1]
        return AutodiffCost(running, terminal, state_dim=self.cost.state_dim,
                            control_dim=self.cost.control_dim,
                            running_params=(lam, rho[:, None].expand(-1, N).contiguous()),
                            terminal_params=(nu, rho))

    def violation(self, X: Tensor, U: Tensor) -> Tensor:
        """(B,) max(max_k max g(x_k, u_k), max |h(x_N)|, 0)."""
        g = self.g(X[:, :-1], U).clamp(min=0.0).flatten(1)
        h = self.h(X[:, -1]).abs()
        return torch.cat([g, h, X.new_zeros(X.shape[0], 1)], dim=1).amax(1)

    @torch.no_grad()
    def solve(self, x0, U0) -> ConstrainedResult:
        """x0 (n,) or (B, n), U0 (N, m) or (B, N, m) (within the control bounds)."""
        batch = batch_inputs(x0, self.dynamics.state_dim, U0=U0, m=self.dynamics.control_dim,
                             finite=True)
        x0, U = batch.x0, batch.U0.clone()  # updated in place per member
        Bn, N = U.shape[:2]
        X = self.dynamics.rollout(x0, U)
        lam = X.new_zeros(Bn, N, self.g(X[:, :-1], U).shape[-1])
        nu = X.new_zeros(Bn, self.h(X[:, -1]).shape[-1])
        rho = X.new_full((Bn,), self.penalty)
        outer = torch.zeros(Bn, dtype=torch.long, device=X.device)
        active = torch.ones(Bn, dtype=torch.bool, device=X.device)
        final = None
        for _ in range(self.max_outer):
            idx = active.nonzero().squeeze(1)
            if idx.numel() == 0:
                break
            cost = self._augmented(lam[idx], rho[idx], nu[idx])
            res = ILQR(self.dynamics.select(idx), cost, **self.options).solve(x0[idx], U[idx])
            final = res if final is None else _scatter(final, res, idx)
            U[idx] = res.U
            outer[idx] += 1
            viol = self.violation(res.X, res.U)
            g, h = self.g(res.X[:, :-1], res.U), self.h(res.X[:, -1])
            met = viol <= self.constraint_tol
            r = rho[idx]
            upd = ~met
            lam[idx[upd]] = torch.clamp(lam[idx[upd]] + r[upd, None, None] * g[upd], min=0.0)
            nu[idx[upd]] = nu[idx[upd]] + r[upd, None] * h[upd]
            capped = r >= self.penalty_max
            rho[idx[upd]] = torch.clamp(r[upd] * self.penalty_factor, max=self.penalty_max)
            active[idx[met | capped]] = False
        viol = self.violation(final.X, final.U)
        status = final.status.clone()
        ok = status == int(Status.CONVERGED)
        status[ok & (viol > self.constraint_tol)] = int(Status.CONSTRAINT_VIOLATION)
        result = dataclasses.replace(final, cost=self.cost.evaluate(final.X, final.U))
        out = ConstrainedResult(result, viol, status, lam, nu, rho, outer)
        return _squeeze(out) if batch.unbatched else out


def _scatter(full: ILQRResult, part: ILQRResult, idx: Tensor) -> ILQRResult:
    """``full`` with members idx replaced by ``part`` (cost histories kept as is)."""
    out = {}
    for f in dataclasses.fields(ILQRResult):
        v = getattr(full, f.name)
        if isinstance(v, Tensor) and f.name != "cost_history":
            v = v.clone()
            v[idx] = getattr(part, f.name)
        out[f.name] = v
    return ILQRResult(**out)


def _squeeze(r: ConstrainedResult) -> ConstrainedResult:
    return ConstrainedResult(r.result.squeeze_batch(), *(getattr(r, f.name)[0] for f in
                                                         dataclasses.fields(r)[1:]))
