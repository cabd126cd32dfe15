"""Sections 4.1-4.2: iLQR drives the pendulum and the arm to their targets."""

import math

import torch

import torch_ilqr as ti
from tests.conftest import pendulum_problem


def test_pendulum_swing_up_thesis_algorithm():
    """Sec. 4.1 with Algorithm 1 as printed (full steps): converges in 5 iterations.
    Measured (explicit Euler, dt = 0.01, N = 100): J = 7.234e-4, |x_N| = 7.06e-4."""
    dyn, cost, x0, U0 = pendulum_problem()
    res = ti.ILQR(dyn, cost, tol=1e-6).solve(x0, U0)
    assert res.converged and int(res.iterations) == 5
    torch.testing.assert_close(res.cost, torch.tensor(7.234003e-4), rtol=1e-6, atol=0)
    assert float(res.X[-1].norm()) < 1e-3
    assert (res.cost_history.diff() < 0).all()
    # the control accelerates, then decelerates to stop at the top (Fig. 4.1)
    assert float(res.U[:40].mean()) * float(res.U[-40:].mean()) < 0


def test_two_link_arm_reaches_target():
    """Sec. 4.2: T = 1, r = 1e-5, only the final joint angles are penalized.
    Measured (RK4, dt = 0.01): J = 2.079e-7, |θ(T) − θ*| = 7.8e-7, 5 iterations."""
    dt, N, r = 0.01, 100, 1e-5
    dyn = ti.discretize(ti.systems.TwoLinkArm(), dt, "rk4")
    target = torch.tensor([math.pi / 2, math.pi / 4, 0.0, 0.0])
    cost = ti.QuadraticCost(torch.zeros(4, 4), 0.5 * r * dt * torch.eye(2),
                            0.5 * torch.diag(torch.tensor([1.0, 1.0, 0.0, 0.0])), target=target)
    x0 = torch.tensor([math.pi / 4, math.pi / 2, 0.0, 0.0])
    res = ti.ILQR(dyn, cost, tol=1e-6).solve(x0, torch.zeros(N, 2))
    assert res.converged
    err = float((res.X[-1, :2] - target[:2]).norm())
    print(f"arm: iterations {int(res.iterations)}, J {float(res.cost):.4g}, error {err:.3g}")
    assert int(res.iterations) == 5 and err < 1e-5
    torch.testing.assert_close(res.cost, torch.tensor(2.079e-7), rtol=1e-3, atol=0)
