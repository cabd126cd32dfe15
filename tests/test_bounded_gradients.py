"""Implicit gradients through solves with control bounds: active controls are fixed and the
adjoint LQ drops them (torch_ilqr/solvers/implicit.py, docs/differentiable.md)."""

import torch
from torch import nn

import torch_ilqr as ti
from tests.test_implicit import _polish, check_fd
from torch_ilqr import problems
from torch_ilqr.solvers import implicit as implicit

TOL = dict(tol=1e-13, line_search=True, max_iter=500)
UMAX = 8.0  # the unbounded swing-up peaks at |u| = 14.7: bounds active on 30 of 40 steps


def _bounded_pendulum(lower=-UMAX, upper=UMAX):
    p = problems.pendulum(horizon=40, dt=0.025, r=1e-2, method="euler")
    p.system.mass = nn.Parameter(torch.tensor(1.2, dtype=torch.float64))
    R = p.cost.R.clone().requires_grad_(True)
    Q = p.cost.Q.clone().requires_grad_(True)
    cost = ti.QuadraticCost(Q, R, p.cost.Qf, target=p.cost.target)
    return p, ti.ILQR(p.dynamics, cost, u_lower=lower, u_upper=upper, **TOL), Q, R


def test_bounded_pendulum_fd_x0_mass_and_weights():
    """x0, mass, Q, R gradients through a solve with active bounds against central
    differences of polished bounded re-solves (rtol 1e-7; the active set does not change:
    the smallest multiplier is 3.6e-4, the nearest free control 0.38 from its bound).  h = 3e-6:
    the FD truncation error of the Q direction is 9.5e-8 at h = 1e-5 (it scales as h²)."""
    p, solver, Q, R = _bounded_pendulum()
    with torch.no_grad():
        res = solver.solve(p.x0, p.zero_controls())
    fixed = implicit.fixed_controls(solver, res.U)
    assert 5 < int(fixed.sum()) < res.U.numel()
    errors = check_fd(solver, p.x0, p.zero_controls(), [p.system.mass, Q, R], h=3e-6)
    assert max(errors) < 1e-7


def test_bounded_gradients_zero_for_fixed_controls_and_gradcheck():
    """Controls at their bound have zero derivative, the free ones not; gradcheck on x0
    (float64, atol 1e-7, rtol 1e-6)."""
    p, solver, _, _ = _bounded_pendulum(lower=-UMAX, upper=torch.full((1,), UMAX))
    with torch.no_grad():
        U = solver.solve(p.x0, p.zero_controls()).U
    fixed = implicit.fixed_controls(solver, U)
    x0 = p.x0.clone().requires_grad_(True)
    res = solver.solve(x0, U)
    rows = [torch.autograd.grad(res.U[k, 0], x0, retain_graph=True)[0] for k in range(U.shape[0])]
    J = torch.stack(rows)
    assert bool((J[fixed[:, 0]] == 0).all()) and bool((J[~fixed[:, 0]].abs().sum(-1) > 0).all())

    def f(x):  # gradients at the optimum, values polished (as test_implicit's gradcheck)
        res = solver.solve(x, U)
        return res.U + (_polish(solver, x.detach(), res.U.detach(), 30).U - res.U).detach()
    assert torch.autograd.gradcheck(f, (x0,), eps=1e-6, atol=1e-7, rtol=1e-6)


def test_bounded_batch_equals_separate_solves():
    """Per-member bounds (B, 1, m) give each member's own gradient (rtol 1e-8)."""
    p, _, _, _ = _bounded_pendulum()
    lo = torch.tensor([-UMAX, -6.0, -100.0], dtype=torch.float64).reshape(3, 1, 1)
    solver = ti.ILQR(p.dynamics, p.cost, u_lower=lo, u_upper=-lo, **TOL)
    x0 = (p.x0 + torch.tensor([[0.0, 0.0], [0.1, 0.0], [0.0, -0.2]],
                              dtype=torch.float64)).requires_grad_(True)
    res = solver.solve(x0, p.zero_controls().expand(3, -1, -1))
    g = torch.autograd.grad(res.U.sum() + res.cost.sum(), x0)[0]
    for b in range(3):
        one = ti.ILQR(p.dynamics, p.cost, u_lower=float(lo[b]), u_upper=float(-lo[b]), **TOL)
        xb = x0[b].detach().clone().requires_grad_(True)
        rb = one.solve(xb, p.zero_controls())
        gb = torch.autograd.grad(rb.U.sum() + rb.cost, xb)[0]
        torch.testing.assert_close(g[b], gb, rtol=1e-8, atol=1e-10)


def test_time_parallel_bounded_gradients_equal_sequential():
    """A bounded time-parallel solve reaches the sequential one's KKT point, so its implicit
    gradients (same active set, same adjoint) equal the sequential ones (rtol 1e-7)."""
    p, seq, Q, R = _bounded_pendulum()
    tp = ti.ILQR(p.dynamics, seq.cost, u_lower=-UMAX, u_upper=UMAX, time_parallel=True, **TOL)
    grads = []
    for solver in (seq, tp):
        x0 = p.x0.clone().requires_grad_(True)
        res = solver.solve(x0, p.zero_controls())
        assert res.statuses()[0] == ti.Status.CONVERGED
        grads.append(torch.autograd.grad(res.U.square().sum() + res.cost, (x0, Q, R)))
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-7, atol=1e-9)
