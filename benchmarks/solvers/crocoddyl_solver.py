"""crocoddyl (PyPI ``crocoddyl``) DDP with Python action models: explicit Euler, analytic
derivatives, one ``ShootingProblem`` per solve (crocoddyl has no batch dim: a batch is solved
member after member, reusing one problem with its ``x0`` reset).

Model: an ``ActionModelAbstract`` subclass in Python whose ``calc`` sets x⁺ = x + dt f(x, u)
and cost l = xᵀQx + uᵀRu (crocoddyl adds the step costs as they are, so J's convention carries
over unchanged; the terminal model's cost is x_NᵀQ_f x_N) and whose ``calcDiff`` sets
F_x = I + dt f_x, F_u = dt f_u, L_x = 2Qx, L_u = 2Ru, L_xx = 2Q, L_uu = 2R, L_xu = 0.
Solver: ``SolverDDP`` (or ``SolverFDDP``), started from the rollout of zero controls
(``is_feasible=True``), ``init_reg`` 1e-9 (crocoddyl's default), ``th_stop`` on crocoddyl's
stopping criterion (Σ_t ‖Q_u,t‖²) and ``th_grad`` on the expected improvement.
"""

from __future__ import annotations

import numpy as np

from benchmarks.problems import Problem
from benchmarks.solvers import Outcome, Runner


def available() -> str | None:
    try:
        import crocoddyl  # noqa: F401
    except ImportError as exc:
        return f"not installed ({exc})"
    return None


def _set(target: np.ndarray, value: np.ndarray) -> None:
    """In-place copy into crocoddyl's data (eigenpy shows an (n, 1) matrix as (n,))."""
    target[...] = np.reshape(value, target.shape)


def _action_model_class():
    import crocoddyl

    class EulerQuadraticAction(crocoddyl.ActionModelAbstract):
        """x⁺ = x + dt f(x, u), l = xᵀQx + uᵀRu; terminal (u None): l = xᵀQ_f x."""

        def __init__(self, problem: Problem, terminal: bool):
            super().__init__(crocoddyl.StateVector(problem.state_dim), problem.control_dim, 1)
            self.problem = problem
            self.W = problem.Qf if terminal else problem.Q
            self.terminal = terminal

        def calc(self, data, x, u=None):
            if u is None or self.terminal:
                data.cost = float(x @ self.W @ x)
                return
            p = self.problem
            _set(data.xnext, p.step(x, u))
            data.cost = float(x @ self.W @ x + u @ p.R @ u)

        def calcDiff(self, data, x, u=None):
            _set(data.Lx, 2.0 * self.W @ x)
            _set(data.Lxx, 2.0 * self.W)
            if u is None or self.terminal:
                return
            p = self.problem
            Fx, Fu = p.step_jacobians(x, u)
            _set(data.Fx, Fx)
            _set(data.Fu, Fu)
            _set(data.Lu, 2.0 * p.R @ u)
            _set(data.Luu, 2.0 * p.R)

    return EulerQuadraticAction


class Crocoddyl(Runner):
    def __init__(self, problem: Problem, x0: np.ndarray, *, solver: str = "ddp",
                 th_stop: float = 1e-16, th_grad: float = 0.0, max_iter: int = 1000,
                 init_reg: float = 1e-9):
        import crocoddyl

        Action = _action_model_class()
        running = Action(problem, terminal=False)
        terminal = Action(problem, terminal=True)
        self.problem = problem
        self.x0 = np.asarray(x0, dtype=np.float64)
        self.shooting = crocoddyl.ShootingProblem(self.x0[0].copy(), [running] * problem.horizon,
                                                  terminal)
        cls = {"ddp": crocoddyl.SolverDDP, "fddp": crocoddyl.SolverFDDP}[solver]
        self.solver = cls(self.shooting)
        self.solver.th_stop = th_stop
        self.solver.th_grad = th_grad
        self.name, self.max_iter, self.init_reg = solver, max_iter, init_reg
        self.us0 = [np.zeros(problem.control_dim) for _ in range(problem.horizon)]

    def settings(self) -> str:
        s = self.solver
        return (f"Solver{self.name.upper()}, th_stop={s.th_stop:g} (Σ‖Q_u‖²), "
                f"th_grad={s.th_grad:g}, maxiter={self.max_iter}, init_reg={self.init_reg:g}, "
                "is_feasible=True, Python ActionModelAbstract")

    def solve(self, max_iter: int | None = None) -> Outcome:
        s, B = self.solver, self.x0.shape[0]
        U = np.empty((B, self.problem.horizon, self.problem.control_dim))
        iters, status, own = np.empty(B, dtype=int), [], np.empty(B)
        for b in range(B):
            self.shooting.x0 = self.x0[b]
            xs = self.shooting.rollout(self.us0)
            ok = s.solve(xs, self.us0, max_iter or self.max_iter, True, self.init_reg)
            U[b] = np.asarray(s.us)
            iters[b], own[b] = s.iter, s.cost
            status.append("converged" if ok else "max_iter")
        return Outcome(U, iters, status, own)

    def own_zero_cost(self) -> np.ndarray:
        out = []
        for x0 in self.x0:
            self.shooting.x0 = x0
            out.append(self.shooting.calc(self.shooting.rollout(self.us0), self.us0))
        return np.array(out)


def make(problem: Problem, x0: np.ndarray, options: dict) -> Runner:
    return Crocoddyl(problem, x0, **options)
