"""Control bounds, AutodiffCost and the augmented Lagrangian against independent references:
brute-force KKT enumeration for the box QP, SciPy SLSQP on the single-shooting problem."""

import itertools
import math

import pytest
import torch

import torch_ilqr as ti
from tests.conftest import pendulum_problem
from tests.shooting import shooting


def _kkt_brute_force(H, g, lo, hi):
    """Every active set {lower, upper, free}^m: the best feasible stationary point."""
    m = g.shape[0]
    best, best_f = None, math.inf
    for sets in itertools.product(range(3), repeat=m):
        x = torch.zeros(m)
        fixed = [i for i in range(m) if sets[i] < 2]
        for i in fixed:
            x[i] = lo[i] if sets[i] == 0 else hi[i]
        free = [i for i in range(m) if sets[i] == 2]
        if free:
            f = torch.tensor(free)
            rhs = -(g[f] + H[f][:, fixed] @ x[fixed]) if fixed else -g[f]
            x[f] = torch.linalg.solve(H[f][:, f], rhs)
        if bool((x < lo - 1e-12).any() or (x > hi + 1e-12).any()):
            continue
        val = float(0.5 * x @ H @ x + g @ x)
        if val < best_f:
            best, best_f = x, val
    return best


@pytest.mark.parametrize("m", [1, 2, 3, 5])
def test_box_qp_matches_brute_force_kkt(m):
    gen = torch.Generator().manual_seed(m)
    B = 40 if m < 5 else 12
    L = torch.randn(B, m, m, generator=gen)
    H = L @ L.mT + 0.1 * torch.eye(m)
    g = 3.0 * torch.randn(B, m, generator=gen)
    lo = -torch.rand(B, m, generator=gen)
    hi = torch.rand(B, m, generator=gen)
    lo[0, 0] = -math.inf  # unbounded entries
    hi[1, -1] = math.inf
    qp = ti.box_qp(H, g, lo, hi)
    assert bool(qp.ok.all())
    assert bool(((qp.x >= lo) & (qp.x <= hi)).all())
    for b in range(B):
        ref = _kkt_brute_force(H[b], g[b], lo[b].clamp(min=-1e300), hi[b].clamp(max=1e300))
        torch.testing.assert_close(qp.x[b], ref, rtol=0, atol=1e-10)
        grad = g[b] + H[b] @ qp.x[b]
        free = qp.free[b]
        assert float(torch.where(free, grad, 0.0).abs().max()) < 1e-9  # stationary on the free set


def test_box_qp_without_active_bounds_is_the_newton_step():
    gen = torch.Generator().manual_seed(7)
    L = torch.randn(6, 3, 3, generator=gen)
    H, g = L @ L.mT + torch.eye(3), torch.randn(6, 3, generator=gen)
    inf = torch.full((6, 3), math.inf)
    qp = ti.box_qp(H, g, -inf, inf)
    torch.testing.assert_close(qp.x, -torch.linalg.solve(H, g), rtol=0, atol=1e-12)
    assert bool(qp.free.all())


def _pendulum(N=40, dt=0.025):
    dyn, cost, x0, U0 = pendulum_problem(N=N, dt=dt)
    return dyn, cost, x0, U0


def _objective(cost):
    return lambda X, U: cost.evaluate(X[None], U[None])[0]


@pytest.mark.parametrize("umax", [3.0, 8.0])
def test_bounded_pendulum_matches_scipy_slsqp(umax):
    dyn, cost, x0, U0 = _pendulum()
    res = ti.ILQR(dyn, cost, tol=1e-13, line_search=True, max_iter=500,
                  u_lower=-umax, u_upper=umax).solve(x0, U0)
    assert res.converged
    assert bool((res.U.abs() <= umax).all())  # never violated
    _, J, sp = shooting(dyn, _objective(cost), x0, U0, lower=-umax, upper=umax)
    assert sp.success
    assert abs(float(res.cost) - J) <= 1e-6 * J
    assert float(res.cost) <= J * (1 + 1e-9)  # iLQR no worse than SLSQP
    clamped = (res.U.abs() >= umax)[:, 0]
    assert bool(clamped.any())  # the bound is active ...
    assert bool((res.K[clamped] == 0).all())  # ... and its feedback rows are zero


def test_bounded_burgers_rom_matches_scipy_slsqp():
    """A two-input Burgers BT ROM (backward Euler) over T = 2 on 10 steps: the reference's cost
    is about 0.1 s an evaluation, so a short horizon keeps SLSQP to seconds."""
    p = ti.problems.burgers(n=16, m=2, horizon=10, dt=0.2)
    rom = ti.problems.reduce(p, ti.problems.balance(p, "bt", 4))
    U0 = rom.zero_controls()
    free = ti.ILQR(rom.dynamics, rom.cost, tol=1e-13, line_search=True).solve(rom.x0, U0)
    umax = 0.5 * float(free.U.abs().max())  # half the unbounded optimum's max |u|
    res = ti.ILQR(rom.dynamics, rom.cost, tol=1e-13, line_search=True, u_lower=-umax,
                  u_upper=umax).solve(rom.x0, U0)
    assert res.converged and bool((res.U.abs() <= umax).all())
    assert bool((res.U.abs() >= umax).any())  # the bound is active
    _, J, sp = shooting(rom.dynamics, _objective(rom.cost), rom.x0, U0, lower=-umax, upper=umax)
    assert sp.success
    assert abs(float(res.cost) - J) <= 1e-6 * J


def test_infinite_and_inactive_bounds_equal_the_unbounded_solver():
    dyn, cost, x0, U0 = _pendulum(N=30, dt=0.03)
    x0 = x0 + torch.tensor([[0.0, 0.0], [0.1, 0.0], [-0.2, 0.3]])
    base = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, time_parallel=False).solve(
        x0, U0.expand(3, -1, -1))
    inf = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, u_lower=-math.inf,
                  u_upper=math.inf, time_parallel=False)
    assert inf.bounds is None  # the unbounded code path
    assert torch.equal(inf.solve(x0, U0.expand(3, -1, -1)).U, base.U)
    # a finite bound far away runs the box-QP path and gives the same iterates
    far = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, u_lower=-1e6,
                  u_upper=torch.full((1,), math.inf), time_parallel=False).solve(
        x0, U0.expand(3, -1, -1))
    torch.testing.assert_close(far.U, base.U, rtol=0, atol=1e-10)
    torch.testing.assert_close(far.K, base.K, rtol=0, atol=1e-8)
    assert torch.equal(far.iterations, base.iterations)


def test_bounds_per_member_with_chunks_and_full_steps():
    dyn, cost, x0, U0 = _pendulum(N=30, dt=0.03)
    B = 5
    umax = torch.linspace(2.0, 6.0, B)[:, None, None]  # (B, 1, 1) per member
    x0b, U0b = x0.expand(B, -1), U0.expand(B, -1, -1)
    opts = dict(tol=1e-10, line_search=True, u_lower=-umax, u_upper=umax)
    whole = ti.ILQR(dyn, cost, **opts).solve(x0b, U0b)
    solver = ti.ILQR(dyn, cost, **opts)
    chunked = ti.ILQR(dyn, cost, memory_budget=2 * solver.bytes_per_member(30), **opts)
    parts = chunked.solve(x0b, U0b)
    torch.testing.assert_close(parts.U, whole.U, rtol=0, atol=1e-13)
    assert bool((whole.U.abs() <= umax).all())
    for b in range(B):
        one = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, u_lower=-float(umax[b]),
                      u_upper=float(umax[b])).solve(x0, U0)
        torch.testing.assert_close(whole.U[b], one.U, rtol=0, atol=1e-12)
    full = ti.ILQR(dyn, cost, tol=1e-8, u_lower=-4.0, u_upper=4.0).solve(x0, U0)
    assert bool((full.U.abs() <= 4.0).all()) and full.status.item() in (0, 1)


@pytest.mark.parametrize("lower,upper,match", [
    (1.0, -1.0, "lower > upper"), (float("nan"), 1.0, "NaN"), (-1.0, float("nan"), "NaN"),
    (math.inf, math.inf, "u_lower must be < \\+inf")])
def test_bad_bounds_raise(lower, upper, match):
    dyn, cost, _, _ = _pendulum()
    with pytest.raises(ValueError, match=match):
        ti.ILQR(dyn, cost, u_lower=lower, u_upper=upper)


def test_infeasible_start_and_bad_shape_raise():
    dyn, cost, x0, U0 = _pendulum()
    solver = ti.ILQR(dyn, cost, u_lower=-1.0, u_upper=1.0)
    with pytest.raises(ValueError, match="feasible start"):
        solver.solve(x0, U0 + 2.0)
    wrong = ti.ILQR(dyn, cost, u_lower=-torch.ones(7, 1), u_upper=1.0)
    with pytest.raises(ValueError, match="broadcast"):
        wrong.solve(x0, U0)


# -- general costs ---------------------------------------------------------------------
def test_autodiff_cost_of_a_quadratic_equals_quadratic_cost():
    dyn, cost, x0, U0 = _pendulum(N=30, dt=0.03)
    x0 = x0 + torch.tensor([[0.0, 0.0], [0.3, -0.1]])
    auto = ti.AutodiffCost.from_quadratic(cost)
    for opts in (dict(line_search=True), dict(line_search=False),
                 dict(line_search=True, u_lower=-5.0, u_upper=5.0)):
        opts = dict(opts, time_parallel=False)  # the sequential mode's two cost paths
        a = ti.ILQR(dyn, cost, tol=1e-10, **opts).solve(x0, U0.expand(2, -1, -1))
        b = ti.ILQR(dyn, auto, tol=1e-10, **opts).solve(x0, U0.expand(2, -1, -1))
        torch.testing.assert_close(b.U, a.U, rtol=0, atol=1e-12)
        torch.testing.assert_close(b.cost, a.cost, rtol=1e-12, atol=0)
        assert torch.equal(a.iterations, b.iterations)


def test_autodiff_derivatives_match_finite_differences_and_gauss_newton():
    gen = torch.Generator().manual_seed(3)
    W = torch.randn(3, 4, generator=gen)

    def resid(x, u):
        return torch.cat([torch.sin(x) * u[..., :1], x @ W[:, :2] + u], dim=-1)
    exact = ti.AutodiffCost(lambda x, u: (resid(x, u) ** 2).sum(-1),
                            lambda x: (torch.cos(x) ** 2).sum(-1))
    gn = ti.AutodiffCost(resid, torch.cos, hessian="gauss_newton")
    X, U = torch.randn(2, 4, 3, generator=gen), torch.randn(2, 3, 2, generator=gen)
    torch.testing.assert_close(gn.evaluate(X, U), exact.evaluate(X, U), rtol=1e-14, atol=0)
    L, LN = exact.quadratize(X, U)
    Lg, _ = gn.quadratize(X, U)
    z = torch.cat([X[0, 1], U[0, 1]]).requires_grad_(True)
    f = (resid(z[:3], z[3:]) ** 2).sum()
    H = torch.autograd.functional.hessian(lambda v: (resid(v[:3], v[3:]) ** 2).sum(), z)
    (g,) = torch.autograd.grad(f, z)
    torch.testing.assert_close(L[0, 1, 0, 1:], 0.5 * g, rtol=1e-12, atol=1e-12)
    w, V = torch.linalg.eigh(0.5 * H)  # exact, its negative eigenvalues set to 0 (convex model)
    torch.testing.assert_close(L[0, 1, 1:, 1:], (V * w.clamp(min=0)) @ V.T, rtol=1e-12,
                               atol=1e-12)
    torch.testing.assert_close(Lg[0, 1, 0, 1:], 0.5 * g, rtol=1e-12, atol=1e-12)  # same g
    J = torch.autograd.functional.jacobian(lambda v: resid(v[:3], v[3:]), z)
    torch.testing.assert_close(Lg[0, 1, 1:, 1:], J.T @ J, rtol=1e-12, atol=1e-12)
    assert float(L[..., 0, 0].abs().max()) == 0.0 and float(LN[..., 0, 0].abs().max()) == 0.0


def test_huber_tracking_cost_matches_scipy_slsqp():
    """A smooth L1 (pseudo-Huber) tracking cost on both angle and torque: non-quadratic.
    T = 1 on 20 steps (SLSQP needs ~25 iterations per unknown)."""
    dyn, _, x0, U0 = _pendulum(N=20, dt=0.05)
    delta = 0.5

    def huber(r):
        return delta**2 * (torch.sqrt(1 + (r / delta) ** 2) - 1)
    cost = ti.AutodiffCost(lambda x, u: 0.1 * huber(x[..., 0]) + 1e-3 * huber(u[..., 0]),
                           lambda x: 10.0 * huber(x).sum(-1), state_dim=2, control_dim=1)
    res = ti.ILQR(dyn, cost, tol=1e-13, line_search=True, max_iter=500).solve(x0, U0)
    assert res.converged
    _, J, sp = shooting(dyn, _objective(cost), x0, U0)
    assert sp.success
    assert abs(float(res.cost) - J) <= 1e-6 * J


def test_nonconvex_cost_is_regularized_to_a_descent():
    dyn, _, x0, U0 = _pendulum(N=30, dt=0.03)
    cost = ti.AutodiffCost(lambda x, u: -0.5 * u[..., 0] ** 2 + 0.01 * u[..., 0] ** 4,
                           lambda x: (x * x).sum(-1))
    res = ti.ILQR(dyn, cost, tol=1e-9, line_search=True, max_iter=300).solve(x0, U0 + 0.1)
    assert res.status.item() == int(ti.Status.CONVERGED)
    assert bool((res.cost_history[1:] <= res.cost_history[:-1]).all())  # never increased


# -- state and terminal constraints --------------------------------------------------
def test_state_constrained_pendulum_matches_scipy_slsqp():
    dyn, cost, x0, U0 = _pendulum(N=20, dt=0.05)
    wmin = -4.0  # the unconstrained swing reaches ω ≈ -4.99

    def path(x, u):
        return wmin - x[..., 1:2]  # ω >= wmin
    solver = ti.ConstrainedILQR(dyn, cost, path_constraint=path, constraint_tol=1e-9,
                                tol=1e-13, max_iter=500)
    res = solver.solve(x0, U0)
    assert torch.equal(U0, torch.zeros_like(U0))  # the caller's U0 is not modified
    assert bool(res.constraints_met()) and float(res.violation) <= 1e-9
    assert float(res.X[:, 1].min()) >= wmin - 1e-9
    _, J, sp = shooting(dyn, _objective(cost), x0, U0, path=path)
    assert sp.success
    assert abs(float(res.cost) - J) <= 1e-6 * J


def test_terminal_equality_and_bounds_with_augmented_lagrangian():
    dyn, cost, x0, U0 = _pendulum()
    target = torch.tensor([0.5, 0.0])
    solver = ti.ConstrainedILQR(dyn, cost, terminal_constraint=lambda x: x - target,
                                constraint_tol=1e-8, tol=1e-13, max_iter=500,
                                u_lower=-15.0, u_upper=15.0)
    res = solver.solve(x0.expand(2, -1), U0.expand(2, -1, -1))
    assert bool(res.constraints_met().all())
    torch.testing.assert_close(res.X[:, -1], target.expand(2, -1), rtol=0, atol=1e-8)
    assert bool((res.U.abs() <= 15.0).all())
    free = ti.ILQR(dyn, cost, tol=1e-13, line_search=True).solve(x0, U0)
    assert float(res.cost[0]) >= float(free.cost)  # the constraint costs something
    torch.testing.assert_close(res.cost[0], res.cost[1], rtol=1e-12, atol=0)


def test_unmet_constraints_are_reported():
    dyn, cost, x0, U0 = _pendulum()
    solver = ti.ConstrainedILQR(dyn, cost, terminal_constraint=lambda x: x[..., :1],
                                max_outer=2, tol=1e-8, u_lower=-0.5, u_upper=0.5)
    res = solver.solve(x0, U0)  # |u| <= 0.5 cannot bring θ from π to 0 in 1 s
    assert not bool(res.constraints_met())
    assert res.status.item() in (int(ti.Status.CONSTRAINT_VIOLATION), int(ti.Status.MAX_ITER))
    assert float(res.violation) > 1.0
