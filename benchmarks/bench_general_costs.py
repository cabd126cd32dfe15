"""iLQR on non-quadratic costs (``ILQR(step_control="proximal")``) against SciPy's L-BFGS-B on
the same single-shooting objective (the controls as unknowns, autograd gradients of an
independent rollout).  Prints a markdown table; one intra-op thread.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python -m benchmarks.bench_general_costs [--quick]

L-BFGS-B gets the objective from ``independent_objective`` (written apart from the library:
NumPy rollouts, the gradient by the adjoint recursion, checked against the library's rollout
and autograd in tests/test_bench_smoke.py) and tight finite tolerances (``FTOL``, ``GTOL``);
``--quick`` (small N, ``quick_size``) is the smoke test, the full run (N = 100) takes a few minutes.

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
# L-BFGS-B's stopping rules (``solve_scipy``)
# relative decrease per iteration; J < 1 here, so an absolute one: 1e-20 is below rounding of
# every J here (>= 1e-7), i.e. "no measurable decrease" (1e-15 stopped the pseudo-Huber
# pendulum 0.4 % above its optimum, which it reaches with this one)
FTOL = 1e-20
GTOL = 1e-12       # max entry of the projected gradient
MAXITER = 100_000
# L-BFGS-B sees the barrier −log s only for slack s >= SLACK_MIN and its C¹ quadratic extension
# below (an +inf outside |v| < v_max stalls its line search at J = 3.5 after 2 iterations);
# the table's J is the exact cost, and the run reports whether the slack stayed above it
SLACK_MIN = 1e-6


@dataclass(frozen=True)
class GeneralProblem:
    name: str
    dynamics: ti.DiscreteDynamics
    cost: ti.AutodiffCost
    x0: torch.Tensor   # (n,)
    horizon: int
    control_dim: int
    kind: str           # the independent objective's model: "huber", "abs", "barrier", "arm"
    dt: float
    target: tuple = ()  # the arm's target angles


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
                          torch.tensor([math.pi, 0.0]), N, 1, "huber", dt)


def pendulum_abs(N: int = 100, dt: float = 0.01) -> GeneralProblem:
    """r dt Σ (√(u² + ε²) − ε) + ½|x_N|²."""
    cost = ti.AutodiffCost(
        lambda x, u: R_CONTROL * dt * (torch.sqrt(u**2 + ABS_EPS**2) - ABS_EPS).sum(-1),
        lambda x: 0.5 * (x**2).sum(-1), state_dim=2, control_dim=1)
    return GeneralProblem(f"pendulum, smooth abs u (N={N})", _pendulum_dynamics(dt), cost,
                          torch.tensor([math.pi, 0.0]), N, 1, "abs", dt)


def pendulum_barrier(N: int = 100, dt: float = 0.01) -> GeneralProblem:
    """½ r dt Σ u² − c dt Σ log(1 − (v/v_max)²) + ½|x_N|²; +inf outside |v| < v_max."""
    def running(x, u):
        slack = 1.0 - (x[..., 1] / V_MAX) ** 2
        return 0.5 * R_CONTROL * dt * (u**2).sum(-1) - BARRIER * dt * torch.log(slack)
    cost = ti.AutodiffCost(running, lambda x: 0.5 * (x**2).sum(-1), state_dim=2,
                           control_dim=1)
    return GeneralProblem(f"pendulum, log-barrier |v| < {V_MAX:g} (N={N})",
                          _pendulum_dynamics(dt), cost, torch.tensor([math.pi, 0.0]), N, 1,
                          "barrier", dt)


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
                          base.x0, N, 2, "arm", dt, tuple(target.tolist()))


PROBLEMS = (pendulum_huber, pendulum_abs, pendulum_barrier, arm_huber_terminal)


def solve_ilqr(problem: GeneralProblem, *, tol: float = 1e-12, max_iter: int = 1000,
               step_control: str = "proximal") -> ti.ILQRResult:
    """iLQR from zero controls."""
    solver = ti.ILQR(problem.dynamics, problem.cost, tol=tol, max_iter=max_iter,
                     line_search=True, step_control=step_control)
    return solver.solve(problem.x0, torch.zeros(problem.horizon, problem.control_dim))


def shooting_objective(problem: GeneralProblem):
    """z (N·m,) -> (J, ∇J): the library's rollout (``DiscreteDynamics.rollout``) and cost,
    differentiated by autograd; a non-finite J (outside a barrier) is +inf.  Slow (per-step
    torch calls, ~0.1 s per call at N = 100): the check of ``independent_objective``."""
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


# -- the independent single-shooting objectives of L-BFGS-B ---------------------------------
def _pendulum_running(kind: str, dt: float):
    """ℓ(x, u) per step and its gradients: x (N, 2), u (N,) -> ℓ (N,), ℓ_v (N,), ℓ_u (N,)."""
    def huber(x, u):
        root = np.sqrt(1.0 + (u / HUBER_WIDTH) ** 2)
        return (R_CONTROL * dt * HUBER_WIDTH**2 * (root - 1.0), 0.0 * u,
                R_CONTROL * dt * u / root)

    def smooth_abs(x, u):
        root = np.sqrt(u * u + ABS_EPS**2)
        return R_CONTROL * dt * (root - ABS_EPS), 0.0 * u, R_CONTROL * dt * u / root

    def barrier(x, u):  # −log s for s >= SLACK_MIN, its quadratic extension below
        v = x[:, 1]
        slack = 1.0 - (v / V_MAX) ** 2
        e = (slack - SLACK_MIN) / SLACK_MIN
        inside = slack >= SLACK_MIN
        log = np.where(inside, np.log(np.maximum(slack, SLACK_MIN)),
                       math.log(SLACK_MIN) + e - 0.5 * e * e)
        dlog = np.where(inside, 1.0 / np.maximum(slack, SLACK_MIN), (1.0 - e) / SLACK_MIN)
        return (0.5 * R_CONTROL * dt * u * u - BARRIER * dt * log,
                BARRIER * dt * dlog * 2.0 * v / V_MAX**2, R_CONTROL * dt * u)

    return {"huber": huber, "abs": smooth_abs, "barrier": barrier}[kind]


def pendulum_objective(kind: str, N: int, dt: float, system=None):
    """z (N,) -> (J, ∇J) of the pendulum problems in NumPy: explicit Euler x⁺ = x + dt f(x, u)
    written out, cost ``_pendulum_running(kind)`` + ½|x_N|², the gradient by the adjoint
    recursion λ_N = x_N, ∇_{u_k} J = ℓ_u + f_uᵀλ_{k+1}, λ_k = ℓ_x + f_xᵀλ_{k+1}."""
    system = ti.systems.InvertedPendulum() if system is None else system
    ml2 = system.mass * system.length**2
    a, c, b = system.gravity / system.length, system.friction / ml2, 1.0 / ml2
    running = _pendulum_running(kind, dt)

    def value_and_grad(z):
        X = np.empty((N + 1, 2))
        X[0] = (math.pi, 0.0)
        th, v = math.pi, 0.0
        for k in range(N):
            th, v = th + dt * v, v + dt * (a * math.sin(th) - c * v + b * z[k])
            X[k + 1] = (th, v)
        ell, ell_v, ell_u = running(X[:N], z)
        J = float(ell.sum()) + 0.5 * float(X[N] @ X[N])
        if not math.isfinite(J):
            return math.inf, np.zeros(N)
        grad = np.empty(N)
        lam_th, lam_v = X[N]
        cos = np.cos(X[:N, 0])
        for k in range(N - 1, -1, -1):
            grad[k] = ell_u[k] + dt * b * lam_v
            lam_th, lam_v = (lam_th + dt * a * cos[k] * lam_v,
                             ell_v[k] + dt * lam_th + (1.0 - dt * c) * lam_v)
        return J, grad
    return value_and_grad


class _ArmModel:
    """The two-link arm's θ̈ = M(θ)⁻¹(u − C(θ, θ̇) − F θ̇) on Python floats (thesis eqs.
    (4.4)-(4.7), the parameters of ``ti.systems.TwoLinkArm()``), and its vector-Jacobian
    product written out by hand."""

    def __init__(self):
        arm = ti.systems.TwoLinkArm()
        self.d1, self.d2, self.d3 = arm.d1, arm.d2, arm.d3
        self.F = arm.friction.tolist()

    def rhs(self, x, u):
        """f(x, u) and what its VJP needs.  x (4 floats), u (2 floats)."""
        d1, d2, d3, F = self.d1, self.d2, self.d3, self.F
        _, th2, w1, w2 = x
        c, s = math.cos(th2), math.sin(th2)
        m11, m12 = d1 + 2.0 * d2 * c, d3 + d2 * c
        r1 = u[0] + w2 * (2.0 * w1 + w2) * d2 * s - (F[0][0] * w1 + F[0][1] * w2)
        r2 = u[1] - w1 * w1 * d2 * s - (F[1][0] * w1 + F[1][1] * w2)
        det = m11 * d3 - m12 * m12
        a1, a2 = (d3 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det
        return (w1, w2, a1, a2), (c, s, m11, m12, r1, r2, det, a1, a2)

    def vjp(self, x, saved, bar):
        """(bar · f_x, bar · f_u) at the point of ``rhs``; bar (4 floats)."""
        d2, d3, F = self.d2, self.d3, self.F
        _, _, w1, w2 = x
        c, s, m11, m12, r1, r2, det, a1, a2 = saved
        n1, n2 = bar[2] / det, bar[3] / det
        det_bar = -(bar[2] * a1 + bar[3] * a2) / det
        r1b, r2b = d3 * n1 - m12 * n2, m11 * n2 - m12 * n1
        m12b = -r2 * n1 - r1 * n2 - 2.0 * m12 * det_bar
        m11b = r2 * n2 + d3 * det_bar
        # r1 = u1 + d2 s (2 w1 w2 + w2²) − F₀·w,  r2 = u2 − d2 s w1² − F₁·w
        w1b = bar[0] - F[0][0] * r1b - F[1][0] * r2b + r1b * d2 * s * 2.0 * w2 \
            - r2b * 2.0 * d2 * s * w1
        w2b = bar[1] - F[0][1] * r1b - F[1][1] * r2b + r1b * d2 * s * (2.0 * w1 + 2.0 * w2)
        sb = r1b * d2 * (2.0 * w1 * w2 + w2 * w2) - r2b * d2 * w1 * w1
        cb = 2.0 * d2 * m11b + d2 * m12b
        return (0.0, sb * c - cb * s, w1b, w2b), (r1b, r2b)


def _axpy(a, x, y):
    return tuple(a * xi + yi for xi, yi in zip(x, y, strict=True))


def arm_objective(N: int, dt: float, target, x0):
    """z (2N,) -> (J, ∇J) of the arm on Python floats: RK4 of ``_ArmModel`` written out, cost
    ½ r dt Σ|u|² + pseudo-Huber(θ_N − θ*), the gradient by the adjoint of the RK4 stages."""
    model, h = _ArmModel(), dt
    x0 = tuple(float(v) for v in x0)

    def value_and_grad(z):
        U = z.reshape(N, 2).tolist()
        x, tape = x0, []
        for u in U:  # RK4: the four stage points and their saved values
            k1, s1 = model.rhs(x, u)
            x2 = _axpy(0.5 * h, k1, x)
            k2, s2 = model.rhs(x2, u)
            x3 = _axpy(0.5 * h, k2, x)
            k3, s3 = model.rhs(x3, u)
            x4 = _axpy(h, k3, x)
            k4, s4 = model.rhs(x4, u)
            tape.append(((x, s1), (x2, s2), (x3, s3), (x4, s4)))
            x = tuple(xi + h / 6.0 * (a + 2.0 * b + 2.0 * c + d)
                      for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True))
        e = [x[i] - target[i] for i in range(2)]
        roots = [math.sqrt(1.0 + (ei / ARM_WIDTH) ** 2) for ei in e]
        J = 0.5 * R_CONTROL * dt * float(z @ z) + sum(
            ARM_WIDTH**2 * (r - 1.0) for r in roots)
        lam = (e[0] / roots[0], e[1] / roots[1], 0.0, 0.0)
        grad = R_CONTROL * dt * z.reshape(N, 2).copy()
        for k in range(N - 1, -1, -1):  # reverse through x⁺ = x + h/6 (k1 + 2k2 + 2k3 + k4)
            (p1, s1), (p2, s2), (p3, s3), (p4, s4) = tape[k]
            gx4, gu4 = model.vjp(p4, s4, tuple(h / 6.0 * v for v in lam))
            gx3, gu3 = model.vjp(p3, s3, _axpy(h, gx4, tuple(h / 3.0 * v for v in lam)))
            gx2, gu2 = model.vjp(p2, s2, _axpy(0.5 * h, gx3, tuple(h / 3.0 * v for v in lam)))
            gx1, gu1 = model.vjp(p1, s1, _axpy(0.5 * h, gx2, tuple(h / 6.0 * v for v in lam)))
            grad[k] += [gu1[i] + gu2[i] + gu3[i] + gu4[i] for i in range(2)]
            lam = tuple(sum(parts) for parts in zip(lam, gx1, gx2, gx3, gx4, strict=True))
        return J, grad.reshape(-1)
    return value_and_grad


def independent_objective(problem: GeneralProblem):
    """The problem's single-shooting objective (J, ∇J) written independently of the library's
    rollout and cost (``problem.kind``), the gradient by the adjoint recursion."""
    if problem.kind == "arm":
        return arm_objective(problem.horizon, problem.dt, problem.target, problem.x0.tolist())
    return pendulum_objective(problem.kind, problem.horizon, problem.dt)


def solve_scipy(problem: GeneralProblem, method: str = "L-BFGS-B", maxiter: int = MAXITER,
                ftol: float = FTOL, gtol: float = GTOL):
    """SciPy on the independent single-shooting objective from zero controls: (J,
    iterations, seconds, OptimizeResult), J the exact cost of its controls (the library's
    rollout and cost: +inf outside a barrier).  L-BFGS-B stops when the relative decrease
    (f_k − f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <= ftol (for these J < 1: absolute), the
    projected gradient's max entry <= gtol, or at ``maxiter``."""
    f = independent_objective(problem)
    z0 = np.zeros(problem.horizon * problem.control_dim)
    options = {"maxiter": maxiter}
    if method == "L-BFGS-B":
        options.update(maxfun=10 * maxiter, ftol=ftol, gtol=gtol, maxcor=50)
    else:
        options.update(gtol=gtol)
    start = time.perf_counter()
    res = scipy.optimize.minimize(f, z0, jac=True, method=method, options=options)
    seconds = time.perf_counter() - start
    return shooting_objective(problem)(res.x)[0], int(res.nit), seconds, res


def _stop_reason(opt, maxiter: int) -> str:
    """L-BFGS-B's stopping test in a word: ftol, gtol, maxiter or "line search" (its line
    search found no decrease: stationary to rounding)."""
    message = str(opt.message)
    if opt.nit >= maxiter:
        return "maxiter"
    for key, word in (("REDUCTION", "ftol"), ("PROJ", "gtol"), ("ABNORMAL", "line search")):
        if key in message:
            return word
    return message


def quick_size(build) -> dict:
    """``--quick``: the pendulum at N = 30, dt = 0.03 (tests/test_general_costs.py's case), the
    arm at N = 20."""
    return dict(N=20) if build is arm_huber_terminal else dict(N=30, dt=0.03)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--quick", action="store_true",
                   help="a smoke test: small N (``quick_size``), L-BFGS-B maxiter 2000")
    p.add_argument("--problems", nargs="+", choices=[b.__name__ for b in PROBLEMS],
                   default=[b.__name__ for b in PROBLEMS])
    p.add_argument("--scipy-maxiter", type=int, default=MAXITER)
    p.add_argument("--step-control", default="proximal", choices=ti.solver.STEP_CONTROLS)
    args = p.parse_args(argv)
    maxiter = min(args.scipy_maxiter, 2000) if args.quick else args.scipy_maxiter
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    print(f"L-BFGS-B: ftol = {FTOL:g}, gtol = {GTOL:g}, maxiter = {maxiter}, maxcor = 50")
    print("| problem | iLQR iters | iLQR s | iLQR J | status | L-BFGS-B iters | L-BFGS-B s | "
          "L-BFGS-B J | L-BFGS-B stop | (J_iLQR − J_LBFGSB) / J_LBFGSB |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for build in PROBLEMS:
        if build.__name__ not in args.problems:
            continue
        problem = build(**(quick_size(build) if args.quick else dict(N=args.horizon)))
        res = solve_ilqr(problem, step_control=args.step_control)
        J_ref, nit, t_ref, opt = solve_scipy(problem, maxiter=maxiter)
        J = float(res.cost)
        row = dict(problem=problem.name, ilqr_iterations=int(res.iterations),
                   ilqr_seconds=res.wall_time, ilqr_J=J, status=res.statuses()[0].name,
                   lbfgsb_iterations=nit, lbfgsb_seconds=t_ref, lbfgsb_J=J_ref,
                   lbfgsb_stop=_stop_reason(opt, maxiter),
                   gap=(J - J_ref) / abs(J_ref))
        rows.append(row)
        print(f"| {row['problem']} | {row['ilqr_iterations']} | {row['ilqr_seconds']:.2f} | "
              f"{J:.10e} | {row['status']} | {nit} | {t_ref:.1f} | {J_ref:.10e} | "
              f"{row['lbfgsb_stop']} | {row['gap']:+.2e} |", flush=True)
    return rows


if __name__ == "__main__":
    main()
