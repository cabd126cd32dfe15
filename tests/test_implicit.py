"""Implicit gradients through ILQR.solve (torch_ilqr.solvers.implicit) against independent
references: central finite differences of full re-solves (directional, h = 1e-5, rtol 1e-5),
closed-form LQR gradients, torch.autograd.gradcheck, separate solves, unrolled autograd."""

from types import SimpleNamespace

import pytest
import torch
from torch import nn

import torch_ilqr as ti
from torch_ilqr import problems
from torch_ilqr.solvers import implicit as implicit

TOL = dict(tol=1e-13, line_search=True, max_iter=300)


def _loss_weights(res, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(res.X.shape, generator=g, dtype=res.X.dtype),
            torch.randn(res.U.shape, generator=g, dtype=res.U.dtype), 0.7)


def _loss(res, w):
    wX, wU, c = w
    return (res.X * wX).sum() + (res.U * wU).sum() + c * res.cost.sum()


def _polish(solver, x0, U, iters=10):
    """``iters`` full Gauss-Newton steps from U whatever the cost does: the optimum to rounding
    (the stopping rule's tol bounds the change of J, which leaves U accurate to about
    sqrt(tol); a cost flat to rounding stops the solver's own loop early)."""
    with torch.no_grad():
        X, U, J = implicit.unrolled(solver, x0.reshape(-1, x0.shape[-1]),
                                    U.reshape(-1, *U.shape[-2:]), iters)
    assert bool(torch.isfinite(U).all())
    shape = (lambda t: t[0]) if x0.ndim == 1 else (lambda t: t)
    return SimpleNamespace(X=shape(X), U=shape(U), cost=shape(J))


def check_fd(solver, x0, U0, tensors, h=1e-5, rtol=1e-7, seed=0, polish=10):
    """Directional central differences of polished re-solves (``polish`` Gauss–Newton steps)
    against the implicit gradient, for x0 and every tensor in ``tensors`` (leaves requiring
    grad); returns relative errors."""
    x0 = x0.detach().clone().requires_grad_(True)
    Up = _polish(solver, x0.detach(), solver.solve(x0.detach(), U0).U, polish).U
    res = solver.solve(x0, Up)
    assert bool(res.ok().all()), res.summary()
    w = _loss_weights(res, seed)
    leaves = [x0, *tensors]
    grads = torch.autograd.grad(_loss(res, w), leaves)
    g = torch.Generator().manual_seed(seed + 1)
    errors = []
    for t, gt in zip(leaves, grads, strict=True):
        d = torch.randn(t.shape, generator=g, dtype=t.dtype)
        if t.ndim == 2 and any(t is b for b in solver.cost.buffers()):
            d = d + d.mT  # cost weights are symmetric: the solver reads only that part
        scale = float(t.detach().abs().max())
        d = d * (scale if scale > 0 else 1.0)  # a relative step
        vals = []
        for s in (1, -1):
            with torch.no_grad():
                t.add_(s * h * d)
                r = _polish(solver, x0.detach(), solver.solve(x0.detach(), Up).U, polish)
                t.sub_(s * h * d)
            vals.append(float(_loss(r, w)))
        fd = (vals[0] - vals[1]) / (2 * h)
        an = float((gt * d).sum())
        errors.append(abs(fd - an) / max(abs(fd), 1.0))
        assert abs(fd - an) <= rtol * max(abs(fd), 1.0), (t.shape, fd, an)
    return errors


def _pendulum(method="euler"):
    p = problems.pendulum(horizon=40, dt=0.025, r=1e-2, method=method)
    p.system.mass = nn.Parameter(torch.tensor(1.2))
    return p


@pytest.mark.parametrize("method", ["euler", "rk4", "backward_euler"])
def test_pendulum_x0_mass_and_cost(method):
    p = _pendulum(method)
    Q = torch.tensor([[0.3, 0.1], [0.1, 0.2]], requires_grad=True)
    R = p.cost.R.clone().requires_grad_(True)
    Qf = p.cost.Qf.clone().requires_grad_(True)
    target = torch.tensor([0.1, -0.2], requires_grad=True)
    cost = ti.QuadraticCost(Q, R, Qf, target=target)
    solver = ti.ILQR(p.dynamics, cost, **TOL)
    leaves = [p.system.mass, Q, R, Qf, target]
    check_fd(solver, torch.tensor([2.5, 0.3]), p.zero_controls(),
             leaves[:2] if method == "backward_euler" else leaves)


def test_arm_rk4_x0_cost_and_running_target():
    p = problems.two_link_arm(horizon=20, dt=0.03, r=1e-3)
    R = p.cost.R.clone().requires_grad_(True)
    target = p.cost.target.clone().requires_grad_(True)
    running = torch.full((4,), 0.1, requires_grad=True)
    Q = (0.01 * torch.eye(4)).requires_grad_(True)
    cost = ti.QuadraticCost(Q, R, p.cost.Qf, target=target, running_target=running)
    check_fd(ti.ILQR(p.dynamics, cost, **TOL), p.x0, p.zero_controls(),
             [R, target, running, Q])


def _lti(n=3, m=2, N=12, dt=0.1):
    from tests.conftest import random_controllable

    A, B = random_controllable(n, m, seed=3)
    sys = ti.systems.QuadraticSystem(A, torch.zeros(n, n, n), B)
    g = torch.Generator().manual_seed(5)
    M = torch.randn(n, n, generator=g)
    Q, Qf, R = 0.1 * (M @ M.T + torch.eye(n)), torch.eye(n), 0.5 * torch.eye(m)
    return sys, Q, R, Qf, N, dt


def test_lti_closed_form_and_model_matrices():
    sys, Q, R, Qf, N, dt = _lti()
    n, m = sys.state_dim, sys.control_dim
    solver = ti.ILQR(ti.discretize(sys, dt, "euler"), ti.QuadraticCost(Q, R, Qf), **TOL)
    x0 = torch.tensor([1.0, -0.5, 0.3], requires_grad=True)
    res = solver.solve(x0, torch.zeros(N, m))
    w = _loss_weights(res)
    gx0, = torch.autograd.grad(_loss(res, w), x0)
    # closed form: X, U linear in x0 (columns from ti.lqr's closed loop), J = x0ᵀ P_0 x0
    sol = ti.lqr(torch.eye(n) + dt * sys.A, dt * sys.B, Q, R, Qf, N)
    Xc, Uc = sol.rollout(torch.eye(n))  # row j: response to e_j
    exact = (Xc * w[0]).sum((1, 2)) + (Uc * w[1]).sum((1, 2)) + w[2] * 2 * sol.P[0] @ x0.detach()
    torch.testing.assert_close(gx0, exact, rtol=1e-9, atol=1e-11)
    sys.A = nn.Parameter(sys.A.clone())
    sys.B = nn.Parameter(sys.B.clone())
    check_fd(solver, x0, torch.zeros(N, m), [sys.A, sys.B])


def _rom():
    p = problems.burgers(n=16, m=2, viscosity=0.05, dt=0.02, horizon=15, input_weight=1.0,
                         sparse=False)
    rom = problems.reduce(p, problems.balance(p, "bt", order=5))
    s = rom.system
    s.A, s.B = nn.Parameter(s.A.clone()), nn.Parameter(s.B.clone())
    s.G.G3.requires_grad_(True)
    return rom


def test_burgers_rom_backward_euler_matrices():
    rom = _rom()
    s = rom.system
    Qr = rom.cost.Q.clone().requires_grad_(True)
    cost = ti.QuadraticCost(Qr, rom.cost.R, rom.cost.Qf)
    check_fd(ti.ILQR(rom.dynamics, cost, **TOL), rom.x0, rom.zero_controls(),
             [s.A, s.B, s.G.G3, Qr])


def test_batch_equals_separate_solves_per_member_target():
    p = _pendulum("rk4")
    x0 = torch.tensor([[2.5, 0.3], [1.0, -0.4], [-2.0, 0.0]], requires_grad=True)
    target = torch.tensor([[0.0, 0.0], [0.2, 0.1], [-0.1, 0.0]], requires_grad=True)
    solver = ti.ILQR(p.dynamics, ti.QuadraticCost(p.cost.Q, p.cost.R, p.cost.Qf, target=target),
                     **TOL)
    res = solver.solve(x0, p.zero_controls())
    w = _loss_weights(res)
    gx, gt, gm = torch.autograd.grad(_loss(res, w), (x0, target, p.system.mass))
    gm_sum = 0.0
    for b in range(3):
        xb = x0[b].detach().requires_grad_(True)
        tb = target[b].detach().requires_grad_(True)
        sb = ti.ILQR(p.dynamics, ti.QuadraticCost(p.cost.Q, p.cost.R, p.cost.Qf, target=tb),
                     **TOL)
        rb = sb.solve(xb, p.zero_controls())
        wb = (w[0][b], w[1][b], w[2])
        g1, g2, g3 = torch.autograd.grad(_loss(rb, wb), (xb, tb, p.system.mass))
        torch.testing.assert_close(gx[b], g1, rtol=1e-8, atol=1e-10)
        torch.testing.assert_close(gt[b], g2, rtol=1e-8, atol=1e-10)
        gm_sum = gm_sum + g3
    torch.testing.assert_close(gm, gm_sum, rtol=1e-8, atol=1e-10)


def test_gradcheck_x0_and_R():
    """gradcheck's own finite differences; each output's value is polished (see _polish) and
    carries the implicit gradient of the solve (the values differ by ~1e-9)."""
    p = problems.pendulum(horizon=15, dt=0.05, r=1e-1)
    x0 = torch.tensor([1.5, 0.2], requires_grad=True)
    scale = torch.tensor(1.0, requires_grad=True)  # R = scale · R_0 (R_0 ~ 1e-3)
    start = _polish(ti.ILQR(p.dynamics, p.cost, **TOL), x0.detach(), ti.ILQR(
        p.dynamics, p.cost, **TOL).solve(x0.detach(), p.zero_controls()).U, 30).U

    def f(x0, scale):
        solver = ti.ILQR(p.dynamics, ti.QuadraticCost(p.cost.Q, scale * p.cost.R, p.cost.Qf),
                         **TOL)
        res = solver.solve(x0, start)  # gradients at the polished optimum
        pol = _polish(solver, x0.detach(), res.U.detach(), 30)
        return tuple(a + (b - a).detach() for a, b in
                     ((res.U, pol.U), (res.X[-1], pol.X[-1]), (res.cost, pol.cost)))

    assert torch.autograd.gradcheck(f, (x0, scale), eps=1e-6, atol=1e-7, rtol=1e-6)


def test_float32_matches_float64():
    p = _pendulum("rk4")
    x64 = torch.tensor([2.5, 0.3], requires_grad=True)
    g64 = torch.autograd.grad(ti.ILQR(p.dynamics, p.cost, **TOL).solve(
        x64, p.zero_controls()).cost, (x64, p.system.mass))
    p.system.float()
    cost32 = ti.QuadraticCost(p.cost.Q.float(), p.cost.R.float(), p.cost.Qf.float())
    x32 = x64.detach().float().requires_grad_(True)
    res = ti.ILQR(p.dynamics, cost32, tol=1e-6, line_search=True).solve(
        x32, p.zero_controls().float())
    g32 = torch.autograd.grad(res.cost, (x32, p.system.mass))
    for a, b in zip(g32, g64, strict=True):
        assert a.dtype == torch.float32
        torch.testing.assert_close(a.double(), b, rtol=1e-3, atol=1e-4)


def test_unconverged_members_get_nan_or_zero_with_warning():
    p = _pendulum()
    x0 = torch.tensor([[2.5, 0.3], [0.1, 0.0]], requires_grad=True)
    solver = ti.ILQR(p.dynamics, p.cost, tol=1e-13, max_iter=2)
    res = solver.solve(x0, p.zero_controls())
    assert not bool(res.ok().any())
    with pytest.warns(UserWarning, match="did not converge"):
        g, gm = torch.autograd.grad(res.cost.sum(), (x0, p.system.mass))
    assert bool(torch.isnan(g).all()) and bool(torch.isnan(gm))
    solver.grad_nonconverged = "zero"
    res = solver.solve(x0, p.zero_controls())
    with pytest.warns(UserWarning):
        g, = torch.autograd.grad(res.cost.sum(), x0)
    assert bool((g == 0).all())


def test_no_graph_under_no_grad_or_without_grad_inputs():
    p = problems.pendulum(horizon=20)
    solver = ti.ILQR(p.dynamics, p.cost)
    x0 = p.x0.clone().requires_grad_(True)
    with torch.no_grad():
        assert solver.solve(x0, p.zero_controls()).U.grad_fn is None
    assert solver.solve(p.x0, p.zero_controls()).U.grad_fn is None
    assert not implicit.needs_grad(solver, p.x0)


def test_unrolled_tends_to_implicit():
    sys, Q, R, Qf, N, dt = _lti()  # LQ: one Gauss-Newton step is exact, so k = 1 suffices
    solver = ti.ILQR(ti.discretize(sys, dt, "euler"), ti.QuadraticCost(Q, R, Qf), **TOL)
    x0 = torch.tensor([[1.0, -0.5, 0.3]], requires_grad=True)
    res = solver.solve(x0, torch.zeros(1, N, 2))
    g_imp, = torch.autograd.grad(res.U.sum(), x0)
    _, U, _ = implicit.unrolled(solver, x0, res.U, 1)
    g_unr, = torch.autograd.grad(U.sum(), x0)
    torch.testing.assert_close(g_unr, g_imp, rtol=1e-9, atol=1e-11)
    p = _pendulum()  # nonlinear: the Gauss-Newton iteration contracts to the implicit value
    solver = ti.ILQR(p.dynamics, p.cost, **TOL)
    x0 = torch.tensor([[2.5, 0.3]], requires_grad=True)
    res = solver.solve(x0, p.zero_controls().unsqueeze(0))
    g_imp, = torch.autograd.grad(res.U.sum(), x0)
    errs = []
    for k in (1, 30):
        _, U, _ = implicit.unrolled(solver, x0, res.U, k)
        errs.append(float((torch.autograd.grad(U.sum(), x0)[0] - g_imp).norm()))
    assert errs[1] < 1e-6 * float(g_imp.norm()) < errs[0]


def test_per_member_model_viscosity_batch():
    """A per-member model (ViscosityBatch reads its member from the leading dim): FD of the
    factors, and the Lagrangian Hessian's vmap over directions keeps members apart."""
    rom = _rom()
    s = rom.system
    from torch_ilqr.systems.viscosity import ViscosityBatch

    batch = ViscosityBatch(ti.systems.QuadraticSystem(s.A.detach(), s.G.G3.detach(),
                                                      s.B.detach()), torch.tensor([0.8, 1.3]))
    batch.factors.requires_grad_(True)
    dyn = ti.discretize(batch, rom.dt, "rk4")
    x0 = torch.stack([rom.x0, 0.5 * rom.x0])
    check_fd(ti.ILQR(dyn, rom.cost, **TOL), x0, rom.zero_controls(), [batch.factors])


def test_quadratic_fast_curvature_equals_the_general_one_and_fd():
    """Explicit Euler of a quadratic ROM: the constant-curvature Hessian (computed once per
    member) equals the per-step torch.func one to 1e-12, and gradients match FD of re-solves."""
    rom = _rom()
    s = rom.system
    dyn = ti.discretize(s, 0.02, "euler")
    assert implicit._quadratic_step(dyn)
    g = torch.Generator().manual_seed(1)
    X = 0.1 * torch.randn(3, 16, s.state_dim, generator=g, dtype=torch.float64)
    U = 0.1 * torch.randn(3, 15, s.control_dim, generator=g, dtype=torch.float64)
    lam = torch.randn(3, 15, s.state_dim, generator=g, dtype=torch.float64)
    cost = rom.cost.like(X)
    fast = implicit.lagrangian_hessian(dyn.step, cost, X, U, lam, quadratic=True)
    slow = implicit.lagrangian_hessian(dyn.step, cost, X, U, lam, quadratic=False)
    torch.testing.assert_close(fast, slow, rtol=1e-12, atol=1e-12)
    check_fd(ti.ILQR(dyn, rom.cost, **TOL), rom.x0, rom.zero_controls(), [s.G.G3])


def test_time_parallel_solve_gradients_equal_sequential():
    """The backward needs only the converged X, U: a time_parallel=True solve's x0-gradient
    equals the sequential one to the solutions' accuracy (measured 6e-10; rtol 1e-8)."""
    p = problems.pendulum(horizon=40, dt=0.025, r=1e-2)
    x0 = p.x0.clone().requires_grad_(True)
    grads = []
    for tp in (False, True):
        res = ti.ILQR(p.dynamics, p.cost, time_parallel=tp, **TOL).solve(x0, p.zero_controls())
        assert bool(res.ok().all())
        grads.append(torch.autograd.grad(_loss(res, _loss_weights(res)), x0)[0])
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-8, atol=0.0)
