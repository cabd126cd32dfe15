"""Control bounds in the time-parallel mode (torch_ilqr.lq.parallel_box) against the sequential
box-DDP solver, single-shooting gradients by autograd (KKT) and separate solves."""

import math

import pytest
import torch

import torch_ilqr as ti
from tests.beyond_helpers import one_thread, tiny_burgers  # noqa: F401 (autouse)
from tests.conftest import pendulum_problem
from torch_ilqr.lq.parallel_box import control_gradient


def _both(problem, x0, U0, lo, hi, tol=1e-10, **kwargs):
    opts = dict(tol=tol, line_search=True, max_iter=500, u_lower=lo, u_upper=hi, **kwargs)
    seq = ti.ILQR(*problem, **opts).solve(x0, U0)
    par = ti.ILQR(*problem, time_parallel=True, **opts).solve(x0, U0)
    return seq, par


def _assert_inside(U, lo, hi):
    lo, hi = torch.as_tensor(lo, dtype=U.dtype), torch.as_tensor(hi, dtype=U.dtype)
    assert bool(((U >= lo) & (U <= hi)).all())  # never violated, not even by rounding


def _shooting_gradient(dyn, cost, x0, U):
    """∂J(rollout(x0, U), U)/∂U by autograd: the single-shooting gradient, (N, m)."""
    U = U.detach().clone().requires_grad_(True)
    with torch.enable_grad():
        X = dyn.rollout(x0[None], U[None])
        (g,) = torch.autograd.grad(cost.evaluate(X, U[None]).sum(), U)
    return g


def _assert_kkt(dyn, cost, x0, U, lo, hi, rtol):
    """Free controls: gradient ~ 0; on a bound: the gradient pushes outward (or ~ 0)."""
    g = _shooting_gradient(dyn, cost, x0, U)
    lo, hi = torch.as_tensor(lo, dtype=U.dtype), torch.as_tensor(hi, dtype=U.dtype)
    at_lo, at_hi = (U <= lo).expand_as(g), (U >= hi).expand_as(g)
    tol = rtol * float(g.abs().max())
    free = ~(at_lo | at_hi)
    zero = g.new_zeros(1)
    assert float(torch.cat([zero, g[free].abs()]).max()) <= tol
    assert float(torch.cat([zero, -g[at_lo]]).max()) <= tol  # lower bound: J falls as u falls
    assert float(torch.cat([zero, g[at_hi]]).max()) <= tol   # upper bound: J falls as u rises
    assert bool((at_lo | at_hi).any())  # the bound is active at the optimum


@pytest.mark.parametrize("umax", [5.0, 15.0])
def test_bounded_pendulum_reaches_the_sequential_optimum(umax):
    """The thesis pendulum (N = 100, benchmarks/problems.py); |u| ≤ 15 is active near the
    unbounded optimum's peak 18.3, |u| ≤ 5 makes the swing-up impossible in 1 s."""
    dyn, cost, x0, U0 = pendulum_problem()
    seq, par = _both((dyn, cost), x0, U0, -umax, umax)
    assert seq.converged and par.converged
    assert par.statuses() == seq.statuses()
    torch.testing.assert_close(par.cost, seq.cost, rtol=1e-8, atol=0)
    torch.testing.assert_close(par.U, seq.U, rtol=0, atol=1e-6 * umax)
    _assert_inside(par.U, -umax, umax)
    # a trajectory of the dynamics (defects closed)
    torch.testing.assert_close(par.X, dyn.rollout(x0, par.U), rtol=0, atol=1e-8)
    _assert_kkt(dyn, cost, x0, par.U, -umax, umax, rtol=1e-6)


def test_bounded_burgers_rom_and_arm_reach_the_sequential_optimum():
    _, rom = tiny_burgers(3)  # unbounded peak max|u| = 0.0253; a tenth of it
    seq, par = _both((rom.dynamics, rom.cost), rom.x0, rom.zero_controls(), -2.5e-3, 2.5e-3)
    assert par.statuses() == seq.statuses() == [ti.Status.CONVERGED]
    torch.testing.assert_close(par.cost, seq.cost, rtol=1e-8, atol=0)
    torch.testing.assert_close(par.U, seq.U, rtol=0, atol=1e-6)
    _assert_inside(par.U, -2.5e-3, 2.5e-3)
    _assert_kkt(rom.dynamics, rom.cost, rom.x0, par.U, -2.5e-3, 2.5e-3, rtol=1e-6)
    arm = ti.problems.two_link_arm(horizon=50, dt=0.02)  # peaks (0.33, 0.081) unbounded
    hi = torch.tensor([0.25, 0.06])  # per control, (m,): 34 of the 100 controls saturate
    seq, par = _both((arm.dynamics, arm.cost), arm.x0, arm.zero_controls(), -hi, hi)
    assert par.statuses() == seq.statuses() == [ti.Status.CONVERGED]
    torch.testing.assert_close(par.cost, seq.cost, rtol=1e-8, atol=0)
    torch.testing.assert_close(par.U, seq.U, rtol=0, atol=1e-5)
    _assert_inside(par.U, -hi, hi)
    _assert_kkt(arm.dynamics, arm.cost, arm.x0, par.U, -hi, hi, rtol=1e-6)


def test_infinite_bounds_are_the_unbounded_path_and_far_bounds_its_iterates():
    dyn, cost, x0, U0 = pendulum_problem(N=40, dt=0.025)
    opts = dict(tol=1e-10, line_search=True, time_parallel=True)
    base = ti.ILQR(dyn, cost, **opts).solve(x0, U0)
    inf = ti.ILQR(dyn, cost, u_lower=-math.inf, u_upper=math.inf, **opts)
    assert inf.bounds is None
    assert torch.equal(inf.solve(x0, U0).U, base.U)
    far = ti.ILQR(dyn, cost, u_lower=-1e6, u_upper=math.inf, **opts).solve(x0, U0)
    torch.testing.assert_close(far.U, base.U, rtol=0, atol=1e-12)
    torch.testing.assert_close(far.cost_history, base.cost_history, rtol=1e-12, atol=0)
    assert torch.equal(far.iterations, base.iterations)


def test_per_member_bounds_equal_separate_solves_and_chunks():
    dyn, cost, x0, U0 = pendulum_problem(N=40, dt=0.025)
    B = 5
    x0 = x0 + 2.0 * torch.randn(B, 2, generator=torch.Generator().manual_seed(1))
    umax = torch.linspace(2.0, 12.0, B)[:, None, None]  # (B, 1, 1) per member
    U0b = U0.expand(B, -1, -1)
    opts = dict(tol=1e-10, line_search=True, time_parallel=True, u_lower=-umax, u_upper=umax)
    whole = ti.ILQR(dyn, cost, **opts).solve(x0, U0b)
    assert len(set(whole.iterations.tolist())) > 1  # members stop at different iterations
    _assert_inside(whole.U, -umax, umax)
    seq = ti.ILQR(dyn, cost, **dict(opts, time_parallel=False)).solve(x0, U0b)
    torch.testing.assert_close(whole.cost, seq.cost, rtol=1e-8, atol=0)
    assert whole.statuses() == seq.statuses()
    budget = 2 * ti.ILQR(dyn, cost, **opts).bytes_per_member(40)
    chunked = ti.ILQR(dyn, cost, memory_budget=budget, **opts).solve(x0, U0b)
    torch.testing.assert_close(chunked.U, whole.U, rtol=0, atol=1e-12)
    assert torch.equal(chunked.iterations, whole.iterations)
    for b in range(B):
        one = ti.ILQR(dyn, cost, **dict(opts, u_lower=-float(umax[b]),
                                        u_upper=float(umax[b]))).solve(x0[b], U0)
        torch.testing.assert_close(whole.U[b], one.U, rtol=0, atol=1e-12)
        assert int(whole.iterations[b]) == int(one.iterations)
        assert int(whole.status[b]) == int(one.status)


def test_float32_full_steps_rollout_init_and_errors():
    dyn, cost, x0, U0 = pendulum_problem()
    ref = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, u_lower=-5.0, u_upper=5.0).solve(x0, U0)
    r32 = ti.ILQR(dyn, cost, tol=1e-5, line_search=True, u_lower=-5.0, u_upper=5.0,
                  time_parallel=True).solve(x0.float(), U0.float())
    assert r32.U.dtype == torch.float32 and r32.converged
    _assert_inside(r32.U, -5.0, 5.0)
    torch.testing.assert_close(r32.cost.double(), ref.cost, rtol=1e-5, atol=0)
    short = pendulum_problem(N=40, dt=0.025)
    for tp in (True, ti.TimeParallel(init="rollout")):
        full = ti.ILQR(*short[:2], tol=1e-10, u_lower=-8.0, u_upper=8.0,
                       time_parallel=tp).solve(short[2], short[3])  # line_search=False
        seq = ti.ILQR(*short[:2], tol=1e-10, u_lower=-8.0, u_upper=8.0).solve(short[2],
                                                                                short[3])
        assert full.statuses() == seq.statuses() == [ti.Status.CONVERGED]
        torch.testing.assert_close(full.cost, seq.cost, rtol=1e-8, atol=0)
        _assert_inside(full.U, -8.0, 8.0)
    solver = ti.ILQR(dyn, cost, u_lower=-1.0, u_upper=1.0, time_parallel=True)
    with pytest.raises(ValueError, match="feasible start"):
        solver.solve(x0, U0 + 2.0)
    with pytest.raises(ValueError, match="lower > upper"):
        ti.ILQR(dyn, cost, u_lower=1.0, u_upper=-1.0, time_parallel=True)


def test_control_gradient_is_the_shooting_gradient_of_the_linear_model():
    """ν_k = r_k + B_kᵀ λ_{k+1} is ½ ∂/∂δu_k of the linear-quadratic model's linear part
    Σ 2(q_kᵀδx_k + r_kᵀδu_k) + 2 q_Nᵀδx_N with δx⁺ = A δx + B δu, δx_0 = 0 (autograd)."""
    g = torch.Generator().manual_seed(3)
    Bn, N, n, m = 2, 9, 3, 2
    A, Bu = torch.randn(Bn, N, n, n, generator=g) / 2, torch.randn(Bn, N, n, m, generator=g)
    q, r, qN = (torch.randn(Bn, N, n, generator=g), torch.randn(Bn, N, m, generator=g),
                torch.randn(Bn, n, generator=g))
    dU = torch.zeros(Bn, N, m, requires_grad=True)
    x, total = torch.zeros(Bn, n), (r * dU).sum()
    for k in range(N):
        total = total + (q[:, k] * x).sum()
        x = (A[:, k] @ x.unsqueeze(-1) + Bu[:, k] @ dU[:, k].unsqueeze(-1)).squeeze(-1)
    total = total + (qN * x).sum()
    (ref,) = torch.autograd.grad(total, dU)
    torch.testing.assert_close(control_gradient(A, Bu, q, r, qN), ref, rtol=1e-12, atol=1e-12)
