"""iLQR on non-quadratic costs (``ILQR(step_control="proximal")``) against SciPy's L-BFGS-B on
the same single-shooting objective (the controls as unknowns, autograd gradients of an
independent rollout).  Prints a markdown table; one intra-op thread.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python -m benchmarks.bench_general_costs

Problems (``PROBLEMS``): the thesis pendulum (explicit Euler, dt = 0.01, x0 = (π, 0)) with a
pseudo-Huber or a smooth-|u| control cost, the pendulum with a quadratic control cost and a
log-barrier on its velocity, and the two-link arm (thesis Sec. 4.2) with a pseudo-Huber
terminal cost.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import torch

import torch_ilqr as ti

R_CONTROL = 1e-5   # the thesis's control weight r
HUBER_WIDTH = 0.5  # d of the pseudo-Huber control cost d²(√(1 + (u/d)²) − 1)
ABS_EPS = 0.1      # ε of the smooth |u|: √(u² + ε²) − ε
V_MAX = 4.0        # velocity bound of the barrier (the quadratic optimum reaches 4.91)
BARRIER = 1e-5     # weight of −log(1 − (v / V_MAX)²) per unit time
ARM_WIDTH = 0.1    # d of the arm's pseudo-Huber terminal cost on the joint angles


@dataclass(frozen=True)
class GeneralProblem:
    name: str
    dynamics: ti.DiscreteDynamics
    cost: ti.AutodiffCost
    x0: torch.Tensor   # (n,)
    horizon: int
    control_dim: int


def _pseudo_huber(z, d):
    return d * d * (torch.sqrt(1.0 + (z / d) ** 2) - 1.0)


def _pendulum_dynamics(dt):
    return ti.discretize(ti.systems.InvertedPendulum(), dt=dt, method="euler")


def pendulum_huber(N: int = 100, dt: float = 0.01) -> GeneralProblem:
    """r dt Σ d²(√(1 + (u/d)²) − 1) + ½|x_N|²."""
    cost = ti.AutodiffCost(
        lambda x, u: R_CONTROL * dt * _pseudo_huber(u, HUBER_WIDTH).sum(-1),
        lambda x: 0.5 * (x**2).sum(-1), state_dim=2, control_dim=1)
    return GeneralProblem(f"pendulum, pseudo-Huber u (N={N})", _pendulum_dynamics(dt), cost,
                          torch.tensor([math.pi, 0.0]), N, 1)


def pendulum_abs(N: int = 100, dt: float = 0.01) -> GeneralProblem:
    """r dt Σ (√(u² + ε²) − ε) + ½|x_N|²."""
    cost = ti.AutodiffCost(
        lambda x, u: R_CONTROL * dt * (torch.sqrt(u**2 + ABS_EPS**2) - ABS_EPS).sum(-1),
        lambda x: 0.5 * (x**2).sum(-1), state_dim=2, control_dim=1)
    return GeneralProblem(f"pendulum, smooth abs u (N={N})", _pendulum_dynamics(dt), cost,
                          torch.tensor([math.pi, 0.0]), N, 1)


def pendulum_barrier(N: int = 100, dt: float = 0.01) -> GeneralProblem:
    """½ r dt Σ u² − c dt Σ log(1 − (v/v_max)²) + ½|x_N|²; +inf outside |v| < v_max."""
    def running(x, u):
        slack = 1.0 - (x[..., 1] / V_MAX) ** 2
        return 0.5 * R_CONTROL * dt * (u**2).sum(-1) - BARRIER * dt * torch.log(slack)
    cost = ti.AutodiffCost(running, lambda x: 0.5 * (x**2).sum(-1), state_dim=2,
                           control_dim=1)
    return GeneralProblem(f"pendulum, log-barrier |v| < {V_MAX:g} (N={N})",
                          _pendulum_dynamics(dt), cost, torch.tensor([math.pi, 0.0]), N, 1)


def arm_huber_terminal(N: int = 100) -> GeneralProblem:
    """Thesis Sec. 4.2 arm (RK4, dt = 0.01): ½ r dt Σ|u|² + Σ_i d²(√(1 + (θ_i − θ*_i)²/d²) − 1)."""
    base = ti.problems.two_link_arm(horizon=N)
    target = base.cost.target[:2]
    dt = base.dt
    cost = ti.AutodiffCost(
        lambda x, u: 0.5 * R_CONTROL * dt * (u**2).sum(-1),
        lambda x: _pseudo_huber(x[..., :2] - target, ARM_WIDTH).sum(-1),
        state_dim=4, control_dim=2)
    return GeneralProblem(f"two-link arm, pseudo-Huber terminal (N={N})", base.dynamics, cost,
                          base.x0, N, 2)


PROBLEMS = (pendulum_huber, pendulum_abs, pendulum_barrier, arm_huber_terminal)


def solve_ilqr(problem: GeneralProblem, *, tol: float = 1e-12, max_iter: int = 1000,
               step_control: str = "proximal") -> ti.ILQRResult:
    """iLQR from zero controls."""
    solver = ti.ILQR(problem.dynamics, problem.cost, tol=tol, max_iter=max_iter,
                     line_search=True, step_control=step_control)
    return solver.solve(problem.x0, torch.zeros(problem.horizon, problem.control_dim))


def shooting_objective(problem: GeneralProblem):
    """z (N·m,) -> (J, ∇J): an independent rollout (``DiscreteDynamics.rollout``) and the
    cost, differentiated by autograd; a non-finite J (outside a barrier) is +inf."""
    shape = (1, problem.horizon, problem.control_dim)

    def value_and_grad(z):
        U = torch.tensor(z, dtype=torch.float64).reshape(shape).requires_grad_(True)
        X = problem.dynamics.rollout(problem.x0.unsqueeze(0), U)
        J = problem.cost.evaluate(X, U)[0]
        if not bool(torch.isfinite(J)):
            return math.inf, np.zeros(z.size)
        (g,) = torch.autograd.grad(J, U)
        return float(J.detach()), g.reshape(-1).numpy()
    return value_and_grad


def solve_scipy(problem: GeneralProblem, method: str = "L-BFGS-B", maxiter: int = 20000):
    """SciPy on the single-shooting objective from zero controls: (J, iterations, seconds,
    OptimizeResult)."""
    f = shooting_objective(problem)
    z0 = np.zeros(problem.horizon * problem.control_dim)
    options = {"maxiter": maxiter}
    if method == "L-BFGS-B":
        options.update(maxfun=10 * maxiter, ftol=1e-16, gtol=1e-14, maxcor=50)
    else:
        options.update(gtol=1e-14)
    start = time.perf_counter()
    res = scipy.optimize.minimize(f, z0, jac=True, method=method, options=options)
    return f(res.x)[0], int(res.nit), time.perf_counter() - start, res


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--scipy-maxiter", type=int, default=20000)
    p.add_argument("--step-control", default="proximal", choices=ti.solver.STEP_CONTROLS)
    args = p.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    print("| problem | iLQR iters | iLQR s | iLQR J | status | L-BFGS-B iters | L-BFGS-B s | "
          "L-BFGS-B J | (J_iLQR − J_LBFGSB) / J_LBFGSB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for build in PROBLEMS:
        problem = build(N=args.horizon)
        res = solve_ilqr(problem, step_control=args.step_control)
        J_ref, nit, t_ref, _ = solve_scipy(problem, maxiter=args.scipy_maxiter)
        J = float(res.cost)
        print(f"| {problem.name} | {int(res.iterations)} | {res.wall_time:.2f} | {J:.8e} | "
              f"{res.statuses()[0].name} | {nit} | {t_ref:.1f} | {J_ref:.8e} | "
              f"{(J - J_ref) / abs(J_ref):+.2e} |", flush=True)


if __name__ == "__main__":
    main()
