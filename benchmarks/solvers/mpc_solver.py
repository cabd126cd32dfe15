"""mpc.pytorch (PyPI ``mpc``, locuslab) in pure iLQR mode: no control bounds, analytic Jacobians.

Translation of a ``Problem`` (N steps, J = Σ xᵀQx + uᵀRu + x_NᵀQ_f x_N):
  * mpc's horizon T = N + 1 with time-major tensors [T, B, ...]: states x_0..x_N and controls
    u_0..u_N, where u_N does not enter the dynamics (mpc rolls out only t < T−1);
  * its cost Σ_t ½ τ_tᵀ C_t τ_t + c_tᵀ τ_t over τ_t = [x_t; u_t]: C_t = 2 diag(Q, R) for t < N,
    C_N = 2 diag(Q_f, R), c = 0.  The R block at t = N keeps Q_uu invertible there (mpc divides
    by it for m = 1); u_N starts at 0 with zero gradient, so it stays 0 and adds nothing;
  * dynamics: an ``nn.Module`` whose forward is the problem's Euler step and whose
    ``grad_input`` returns its analytic Jacobians, in torch float64 (``GradMethods.ANALYTIC``).
Stopping (mpc's own rule): max over the batch of ‖full control step‖₂ < eps, or more than
``not_improved_lim`` iterations without improving any member; ``best_cost_eps = 0`` so that
only non-increasing iterates are kept as "best" (mpc's default 1e-4 is absolute and larger than
the pendulum's optimal cost).  eps = 1e-8: on the pendulum ‖du‖₂ stalls at 4.3e-9 (round-off;
Q_uu = r dt = 1e-7) once the cost has stopped changing, so 1e-10 would run to lqr_iter.
The line search (decay 0.2, up to 10 trials) is batch-wide: it
repeats the whole batch's rollout while any member's cost rose.
"""

from __future__ import annotations

import numpy as np

from benchmarks.problems import Problem
from benchmarks.solvers import Outcome, Runner


def available() -> str | None:
    try:
        from mpc import mpc  # noqa: F401  (imports torch too: the memory baseline needs it)
    except ImportError as exc:
        return f"not installed ({exc})"
    return None


def _dynamics_module(problem: Problem):
    import torch

    tp = problem.map_arrays(lambda a: torch.as_tensor(a, dtype=torch.float64))

    class EulerDynamics(torch.nn.Module):
        """x⁺ = x + dt f(x, u); x (B, n), u (B, m).  grad_input -> (B, n, n), (B, n, m)."""

        def forward(self, x, u):
            return tp.step(x, u)

        def grad_input(self, x, u):
            return tp.step_jacobians(x, u)

    return EulerDynamics()


def _quad_cost(problem: Problem):
    """mpc QuadCost C [T, n+m, n+m], c [T, n+m] with T = N + 1 (module docstring)."""
    import torch
    from mpc.mpc import QuadCost

    n, m, N = problem.state_dim, problem.control_dim, problem.horizon
    C = np.zeros((N + 1, n + m, n + m))
    C[:, :n, :n] = 2.0 * problem.Q
    C[N, :n, :n] = 2.0 * problem.Qf
    C[:, n:, n:] = 2.0 * problem.R
    return QuadCost(torch.as_tensor(C), torch.zeros(N + 1, n + m, dtype=torch.float64))


class MPCPytorch(Runner):
    def __init__(self, problem: Problem, x0: np.ndarray, *, eps: float = 1e-8,
                 max_iter: int = 1000, not_improved_lim: int = 5):
        import torch

        self.torch, self.problem = torch, problem
        self.x0 = torch.as_tensor(x0, dtype=torch.float64)
        self.dx = _dynamics_module(problem)
        self.cost = _quad_cost(problem)
        self.eps, self.max_iter, self.not_improved_lim = eps, max_iter, not_improved_lim

    def settings(self) -> str:
        return (f"MPC(lqr_iter={self.max_iter}, eps={self.eps:g} on ‖du‖₂, "
                f"not_improved_lim={self.not_improved_lim}, best_cost_eps=0, "
                "GradMethods.ANALYTIC, u_lower=u_upper=None, exit_unconverged=False, "
                "detach_unconverged=False, backprop=False)")

    def _solver(self, lqr_iter: int):
        from mpc import mpc

        class Counting(mpc.MPC):
            """MPC that counts its iLQR iterations and keeps the last full step norms."""

            iterations = 0
            last_du = None

            def solve_lqr_subproblem(self, *args, no_op_forward=False, **kwargs):
                out = super().solve_lqr_subproblem(*args, no_op_forward=no_op_forward, **kwargs)
                if not no_op_forward:
                    self.iterations += 1
                    self.last_du = out[4]
                return out

        p = self.problem
        return Counting(
            p.state_dim, p.control_dim, p.horizon + 1, u_lower=None, u_upper=None,
            lqr_iter=lqr_iter, grad_method=mpc.GradMethods.ANALYTIC, verbose=-1, eps=self.eps,
            n_batch=self.x0.shape[0], exit_unconverged=False, detach_unconverged=False,
            backprop=False, not_improved_lim=self.not_improved_lim, best_cost_eps=0.0,
        )

    def solve(self, max_iter: int | None = None) -> Outcome:
        lqr_iter = max_iter or self.max_iter
        solver = self._solver(lqr_iter)
        with self.torch.no_grad():
            _, u, costs = solver(self.x0, self.cost, self.dx)
        B = self.x0.shape[0]
        if float(solver.last_du.max()) < self.eps:
            word = "converged"
        elif solver.iterations >= lqr_iter:
            word = "max_iter"
        else:
            word = "not_improved"
        U = u[: self.problem.horizon].permute(1, 0, 2).detach().numpy()
        return Outcome(U, np.full(B, solver.iterations), [word] * B,
                       costs.detach().numpy().copy())

    def own_zero_cost(self) -> np.ndarray:
        from mpc import util

        p = self.problem
        u0 = self.torch.zeros(p.horizon + 1, self.x0.shape[0], p.control_dim,
                              dtype=self.torch.float64)
        C, c = self.cost
        B = self.x0.shape[0]
        from mpc.mpc import QuadCost

        full = QuadCost(C[:, None].expand(-1, B, -1, -1), c[:, None].expand(-1, B, -1))
        return util.get_cost(p.horizon + 1, u0, full, self.dx, x_init=self.x0).numpy()


def make(problem: Problem, x0: np.ndarray, options: dict) -> Runner:
    return MPCPytorch(problem, x0, **options)
