"""iLQR on a non-quadratic cost against SciPy: the pendulum (explicit Euler) with a pseudo-Huber
control cost, whose curvature fades as |u| grows (docs/general_costs.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize
import torch

import torch_ilqr as ti

N, DT, R, D = 30, 0.03, 1e-5, 0.5  # horizon, step, control weight, Huber width
G, FRICTION = 9.8, 0.01             # thesis pendulum, m = l = 1


def _cost():
    return ti.AutodiffCost(
        lambda x, u: R * DT * (D * D * (torch.sqrt(1 + (u / D) ** 2) - 1)).sum(-1),
        lambda x: 0.5 * (x**2).sum(-1))


def _numpy_objective(u):
    """J and dJ/du by an independent NumPy rollout and its hand-written adjoint."""
    xs = np.empty((N + 1, 2))
    xs[0] = (math.pi, 0.0)
    for t in range(N):
        x1, x2 = xs[t]
        xs[t + 1] = (x1 + DT * x2, x2 + DT * (G * math.sin(x1) - FRICTION * x2 + u[t]))
    s = np.sqrt(1 + (u / D) ** 2)
    J = 0.5 * xs[N] @ xs[N] + R * DT * D * D * (s - 1).sum()
    lam, grad = xs[N].copy(), np.empty(N)
    for t in reversed(range(N)):
        grad[t] = R * DT * u[t] / s[t] + DT * lam[1]
        x1 = xs[t, 0]
        lam = np.array([lam[0] + DT * G * math.cos(x1) * lam[1],
                        DT * lam[0] + (1 - DT * FRICTION) * lam[1]])
    return J, grad


@pytest.fixture(scope="module")
def lbfgsb():
    res = scipy.optimize.minimize(_numpy_objective, np.zeros(N), jac=True, method="L-BFGS-B",
                                  options=dict(maxiter=100000, maxfun=200000, ftol=1e-16,
                                               gtol=1e-14, maxcor=50))
    return res


def test_numpy_reference_is_the_same_objective():
    """The NumPy objective equals the library's rollout cost (rounding, 1e-13 relative)."""
    u = np.linspace(-3.0, 5.0, N)
    dyn = ti.discretize(ti.systems.InvertedPendulum(), dt=DT, method="euler")
    U = torch.tensor(u).reshape(1, N, 1)
    X = dyn.rollout(torch.tensor([[math.pi, 0.0]]), U)
    assert _numpy_objective(u)[0] == pytest.approx(float(_cost().evaluate(X, U)), rel=1e-13)


def test_proximal_ilqr_reaches_the_lbfgsb_optimum(lbfgsb):
    """CONVERGED in <= 200 iterations at L-BFGS-B's optimum or a better one.

    Tolerance: both solve the same smooth problem to stationarity; J near a minimizer differs
    by O(|δU|²), and L-BFGS-B stops on a relative reduction of ftol·eps (~1e-32) with its
    gradient at ~1e-14·|∇J₀|; iLQR at tol = 1e-12.  The brief's 1e-6 relative gap is far
    above both stopping rules, so a failure means a different (worse) stationary point."""
    dyn = ti.discretize(ti.systems.InvertedPendulum(), dt=DT, method="euler")
    solver = ti.ILQR(dyn, _cost(), tol=1e-12, max_iter=200, line_search=True,
                     step_control="proximal")
    res = solver.solve(torch.tensor([math.pi, 0.0]), torch.zeros(N, 1))
    assert res.statuses() == [ti.Status.CONVERGED]
    assert int(res.iterations) <= 200
    J_ref = float(lbfgsb.fun)
    assert float(res.cost) <= J_ref * (1 + 1e-6)
    # and iLQR's controls are stationary for the independent objective: |∇J| relative to
    # the gradient at U = 0, well below the 1e-6 gap's square root (O(|δU|²) argument)
    g = _numpy_objective(res.U.reshape(-1).numpy())[1]
    g0 = _numpy_objective(np.zeros(N))[1]
    assert np.linalg.norm(g) <= 1e-5 * np.linalg.norm(g0)


def test_relative_shift_stalls_and_says_so():
    """The default relative shift does not converge here; its status says so (MAX_ITER)."""
    dyn = ti.discretize(ti.systems.InvertedPendulum(), dt=DT, method="euler")
    res = ti.ILQR(dyn, _cost(), tol=1e-12, max_iter=30, line_search=True).solve(
        torch.tensor([math.pi, 0.0]), torch.zeros(N, 1))
    assert res.statuses() == [ti.Status.MAX_ITER]
    assert "proximal" in ti.Status.MAX_ITER.message


def test_proximal_rejects_compiled_backward():
    dyn = ti.discretize(ti.systems.InvertedPendulum(), dt=DT, method="euler")
    with pytest.raises(ValueError, match="proximal"):
        ti.ILQR(dyn, _cost(), line_search=True, step_control="proximal", backward="compiled")
    with pytest.raises(ValueError, match="step_control"):
        ti.ILQR(dyn, _cost(), step_control="tassa")
