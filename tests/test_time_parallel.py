"""Time-parallel iLQR (torch_ilqr.solvers.time_parallel) against the sequential solver, and its
scans (torch_ilqr.lq.scan, torch_ilqr.lq.parallel) against loops and ti.lqr."""

import math

import pytest
import torch

import torch_ilqr as ti
from tests.beyond_helpers import one_thread, tiny_burgers  # noqa: F401 (autouse)
from tests.conftest import DEVICES, pendulum_problem
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.parallel import solve_lq


# -- scans -----------------------------------------------------------------------------------
@pytest.mark.parametrize("N", [1, 2, 3, 4, 5, 7, 8, 16, 17, 33])
@pytest.mark.parametrize("reverse", [False, True])
@pytest.mark.parametrize("method", ["odd-even", "doubling"])
def test_associative_scan_of_matrix_products_equals_a_loop(N, reverse, method):
    g = torch.Generator().manual_seed(N)
    M = torch.randn(2, N, 3, 3, generator=g)
    (out,) = ti.associative_scan(lambda a, b: (b[0] @ a[0],), (M,), dim=1, reverse=reverse,
                                 method=method)
    order = reversed(range(N)) if reverse else range(N)
    acc = torch.eye(3).expand(2, 3, 3)
    for t in order:  # non-commutative: out_t = M_t ⋯ M_0 (reverse: M_{N−1} ⋯ M_t)
        acc = M[:, t] @ acc if not reverse else acc @ M[:, t]
        torch.testing.assert_close(out[:, t], acc, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("N", [1, 6, 31])
@pytest.mark.parametrize("method", ["odd-even", "doubling", "compiled"])
def test_affine_scan_equals_a_loop(N, method):
    if method == "compiled" and not compiled_lq.available():
        pytest.skip("numba is not installed")
    g = torch.Generator().manual_seed(1)
    M, c, z0 = (torch.randn(3, N, 4, 4, generator=g) / 2, torch.randn(3, N, 4, generator=g),
                torch.randn(3, 4, generator=g))
    Z = ti.affine_scan(M, c, z0, method=method)
    z = z0
    for t in range(N):
        z = (M[:, t] @ z.unsqueeze(-1)).squeeze(-1) + c[:, t]
        torch.testing.assert_close(Z[:, t + 1], z, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(Z[:, 0], z0, rtol=0, atol=0)


def test_scan_rejects_bad_input():
    with pytest.raises(ValueError, match="same size along dim"):
        ti.associative_scan(lambda a, b: a, (torch.zeros(1, 3), torch.zeros(1, 4)))
    with pytest.raises(ValueError, match="dim must be >= 0"):
        ti.associative_scan(lambda a, b: a, (torch.zeros(1, 3),), dim=-1)
    with pytest.raises(ValueError, match="method must be one of"):
        ti.associative_scan(lambda a, b: a, (torch.zeros(1, 3),), method="blelloch")
    with pytest.raises(ValueError, match=r"M must be \(B, N, n, n\)"):
        ti.affine_scan(torch.zeros(2, 3, 4), torch.zeros(2, 3), torch.zeros(2, 4))


# -- the LQ subproblem with defects ------------------------------------------------------------
def _random_ltv(Bn=3, N=37, n=4, m=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    L = torch.randn(n, n, generator=g)
    return dict(A=torch.randn(Bn, N, n, n, generator=g) / 2,
                Bu=torch.randn(Bn, N, n, m, generator=g), d=torch.randn(Bn, N, n, generator=g),
                Q=L @ L.T / n, R=0.3 * torch.eye(m), Qf=torch.eye(n),
                q=torch.randn(Bn, N, n, generator=g), r=torch.randn(Bn, N, m, generator=g),
                qN=torch.randn(Bn, n, generator=g))


def _sequential_lq(A, Bu, d, Q, R, Qf, q, r, qN):
    """The textbook Riccati recursion with affine terms, then the forward loop."""
    Bn, N, n, m = Bu.shape
    S, s = Qf.expand(Bn, n, n), qN
    Ss, ss, Gs = [S], [s], [None] * N
    for k in reversed(range(N)):
        a, b = A[:, k], Bu[:, k]
        v = s + (S @ d[:, k, :, None])[..., 0]
        Quu = R + b.mT @ S @ b
        Qu, Qx = r[:, k] + (b.mT @ v[..., None])[..., 0], q[:, k] + (a.mT @ v[..., None])[..., 0]
        Qux = b.mT @ S @ a
        Gs[k] = -torch.linalg.solve(Quu, torch.cat([Qu[..., None], Qux], -1))
        S = Q + a.mT @ S @ a + Qux.mT @ Gs[k][..., 1:]
        s = Qx + (Qux.mT @ Gs[k][..., :1])[..., 0]
        Ss.insert(0, 0.5 * (S + S.mT))
        ss.insert(0, s)
    x, xs, us = torch.zeros(Bn, n), [torch.zeros(Bn, n)], []
    for k in range(N):
        u = Gs[k][..., 0] + (Gs[k][..., 1:] @ x[..., None])[..., 0]
        x = (A[:, k] @ x[..., None] + Bu[:, k] @ u[..., None])[..., 0] + d[:, k]
        xs.append(x)
        us.append(u)
    return (torch.stack(Ss, 1), torch.stack(ss, 1), torch.stack(Gs, 1), torch.stack(xs, 1),
            torch.stack(us, 1))


@pytest.mark.parametrize("method", ["scan", "compiled"])
@pytest.mark.parametrize("seed,N,n,m", [(0, 37, 4, 2), (1, 64, 3, 1), (2, 5, 6, 3)])
def test_parallel_lq_equals_the_sequential_recursion(seed, N, n, m, method):
    if method == "compiled" and not compiled_lq.available():
        pytest.skip("numba is not installed")
    p = _random_ltv(N=N, n=n, m=m, seed=seed)
    sol = solve_lq(**p, method=method)
    S, s, G, dX, dU = _sequential_lq(**p)
    for got, want in ((sol.S, S), (sol.s, s), (sol.G, G), (sol.dX, dX), (sol.dU, dU)):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10 * float(want.abs().max()))
    assert sol.ok.all()


def test_parallel_lq_riccati_equals_ti_lqr():
    """No affine terms: S_k is ti.lqr's P_k and the gains are −K_k."""
    g = torch.Generator().manual_seed(4)
    N, n, m = 50, 3, 2
    A, B = torch.randn(N, n, n, generator=g) / 2, torch.randn(N, n, m, generator=g)
    Q, R, Qf = torch.eye(n), 0.5 * torch.eye(m), 2.0 * torch.eye(n)
    ref = ti.lqr(A, B, Q, R, Qf, N)
    z = torch.zeros
    sol = solve_lq(A[None], B[None], z(1, N, n), Q, R, Qf, z(1, N, n), z(1, N, m), z(1, n))
    torch.testing.assert_close(sol.S[0], ref.P, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(sol.G[0, ..., 1:], -ref.K, rtol=1e-10, atol=1e-10)
    assert float(sol.dX.abs().max()) == 0.0


# -- the solver against the sequential one ----------------------------------------------------
def _both(problem, x0, U0, tol=1e-10, **kwargs):
    seq = ti.ILQR(*problem, tol=tol, **kwargs).solve(x0, U0)
    par = ti.ILQR(*problem, tol=tol, time_parallel=True, **kwargs).solve(x0, U0)
    return seq, par


def _assert_same_optimum(seq, par, rtol=1e-8):
    torch.testing.assert_close(par.cost, seq.cost, rtol=rtol, atol=0)
    assert par.statuses() == seq.statuses()
    defect = par.X[..., 1:, :] - seq.X[..., 1:, :]
    assert float(defect.abs().max()) <= 1e-4 * (1 + float(seq.X.abs().max()))


@pytest.mark.parametrize("method", ["euler", "rk4", "backward_euler"])
@pytest.mark.parametrize("line_search", [False, True])
def test_pendulum_reaches_the_sequential_optimum(method, line_search):
    dyn, cost, x0, U0 = pendulum_problem(method, N=60, dt=1.0 / 60)
    seq, par = _both((dyn, cost), x0, U0, line_search=line_search)
    assert seq.converged
    _assert_same_optimum(seq, par)
    # the states are a trajectory of the dynamics (defects closed)
    torch.testing.assert_close(par.X, dyn.rollout(x0, par.U), rtol=0, atol=1e-8)


def test_arm_reaches_the_sequential_optimum():
    arm = ti.problems.two_link_arm(horizon=50, dt=0.02)
    seq, par = _both((arm.dynamics, arm.cost), arm.x0, arm.zero_controls(), line_search=True)
    _assert_same_optimum(seq, par)


@pytest.mark.parametrize("model", ["fom", "rom"])
def test_burgers_backward_euler_reaches_the_sequential_optimum(model):
    fom, rom = tiny_burgers(3)
    p = fom if model == "fom" else rom
    seq, par = _both((p.dynamics, p.cost), p.x0, p.zero_controls())
    _assert_same_optimum(seq, par)


def test_rollout_and_constant_initial_trajectories_reach_the_same_optimum():
    _, rom = tiny_burgers(3)
    dyn, cost, x0, U0 = rom.dynamics, rom.cost, rom.x0, rom.zero_controls()
    seq = ti.ILQR(dyn, cost, tol=1e-10).solve(x0, U0)
    par = ti.ILQR(dyn, cost, tol=1e-10, time_parallel=True).solve(x0, U0)
    assert float(par.cost_history[0]) != float(seq.cost_history[0])  # infeasible start
    _assert_same_optimum(seq, par)
    rolled = ti.ILQR(dyn, cost, tol=1e-10,
                     time_parallel=ti.TimeParallel(init="rollout")).solve(x0, U0)
    assert float(rolled.cost_history[0]) == float(seq.cost_history[0])
    _assert_same_optimum(seq, rolled)


def test_batch_equals_separate_solves_and_per_member_convergence():
    dyn, cost, x0, _ = pendulum_problem(N=40, dt=0.025)
    x0 = x0 + 4.0 * torch.randn(6, 2, generator=torch.Generator().manual_seed(1))
    U0 = torch.zeros(40, 1)
    solver = ti.ILQR(dyn, cost, tol=1e-9, line_search=True, time_parallel=True)
    batch = solver.solve(x0, U0)
    assert len(set(batch.iterations.tolist())) > 1  # members stop at different iterations
    for i in range(6):
        one = solver.solve(x0[i], U0)
        torch.testing.assert_close(batch.U[i], one.U, rtol=0, atol=1e-10)
        torch.testing.assert_close(batch.cost[i], one.cost, rtol=1e-10, atol=0)
        assert int(batch.iterations[i]) == int(one.iterations)
        assert int(batch.status[i]) == int(one.status)
        h = batch.cost_history[: int(one.iterations) + 1, i]
        torch.testing.assert_close(h, one.cost_history, rtol=1e-10, atol=0)


def test_per_member_models_and_memory_budget():
    """A stacked batch of ROMs (each member its own model), chunked solves identical."""
    fom, _ = tiny_burgers(3)
    A, B, C = (M.numpy() for M in (fom.system.A, fom.system.B, fom.system.C))
    projections = [ti.reduction.balanced_truncation(A, B, C, r) for r in (2, 3, 4)]
    roms = ti.problems.reduce(fom, projections)
    x0, U0 = roms.x0, roms.zero_controls().expand(3, -1, -1)
    seq, par = _both((roms.dynamics, roms.cost), x0, U0)
    _assert_same_optimum(seq, par)
    solver = ti.ILQR(roms.dynamics, roms.cost, tol=1e-10, time_parallel=True, memory_budget=1)
    solver.memory_budget = 2 * solver.bytes_per_member(roms.horizon)
    chunked = solver.solve(x0, U0)
    torch.testing.assert_close(chunked.U, par.U, rtol=0, atol=1e-12)
    assert torch.equal(chunked.iterations, par.iterations)


def test_statuses_of_a_diverging_member_match():
    dyn = ti.DiscreteDynamics(lambda x, u: x + torch.expm1(u), state_dim=1, control_dim=1)
    cost = ti.QuadraticCost(torch.zeros(1, 1), 1e-3 * torch.eye(1), torch.eye(1))
    x0 = torch.tensor([[-1.0], [-1e5]])
    seq, par = _both((dyn, cost), x0, torch.zeros(10, 1), tol=1e-9, max_iter=100)
    assert par.statuses() == seq.statuses() == [ti.Status.CONVERGED, ti.Status.DIVERGED]
    torch.testing.assert_close(par.X[1, 0], x0[1])
    assert torch.isfinite(par.X).all() and torch.isfinite(par.cost).all()
    robust = ti.ILQR(dyn, cost, tol=1e-9, max_iter=200, line_search=True,
                     time_parallel=True).solve(x0, torch.zeros(10, 1))
    assert not (robust.status == int(ti.Status.DIVERGED)).any()
    phi_ok = robust.cost_history[-1] <= robust.cost_history[0]
    assert phi_ok.all()


def test_max_iter_status_and_shapes():
    dyn, cost, x0, U0 = pendulum_problem(N=20, dt=0.05)
    one = ti.ILQR(dyn, cost, max_iter=2, time_parallel=True).solve(x0, U0)
    assert one.statuses() == [ti.Status.MAX_ITER]
    assert one.X.shape == (21, 2) and one.K.shape == (20, 1, 2) and one.k.shape == (20, 1)
    assert one.cost_history.shape == (3,)
    with pytest.raises(ValueError, match="time_parallel must be a bool or a TimeParallel"):
        ti.ILQR(dyn, cost, time_parallel="yes")
    with pytest.raises(ValueError, match="init must be one of"):
        ti.TimeParallel(init="zeros")


@pytest.mark.parametrize("device", DEVICES)
def test_float32_and_devices(device):
    dyn, cost, x0, U0 = pendulum_problem()
    ref = ti.ILQR(dyn, cost, tol=1e-10).solve(x0, U0)
    res = ti.ILQR(dyn.to(device), cost.to(device), tol=1e-4, time_parallel=True).solve(
        x0.to(device, torch.float32), U0.to(device, torch.float32))
    assert res.X.dtype == torch.float32 and res.X.device.type == device
    assert res.converged
    torch.testing.assert_close(res.cost.double().cpu(), ref.cost, rtol=1e-3, atol=0)
    torch.testing.assert_close(res.U.double().cpu(), ref.U, rtol=0, atol=2e-2)
    if device != "cpu":
        res64 = ti.ILQR(dyn.to(device), cost.to(device), tol=1e-10, time_parallel=True).solve(
            x0.to(device), U0.to(device))
        torch.testing.assert_close(res64.cost.cpu(), ref.cost, rtol=1e-8, atol=0)


def test_burgers_n101_and_its_rom_reach_the_sequential_optimum():
    """The thesis mesh (n = 101, T = 1) on 40 steps: the FOM still needs ~27 line-searched
    iterations from zero controls."""
    fom = ti.problems.burgers(n=101, horizon=40, dt=0.025)
    rom = ti.problems.reduce(fom, ti.problems.balance(fom, order=5))
    for p in (rom, fom):
        seq, par = _both((p.dynamics, p.cost), p.x0, p.zero_controls(), line_search=True)
        _assert_same_optimum(seq, par)
    assert math.isfinite(float(par.cost))


# -- a warm-started state trajectory (solve(..., X0=)) ------------------------------------
def test_x0_trajectory_warm_start_reaches_the_same_optimum_in_fewer_iterations():
    dyn, cost, x0, U0 = pendulum_problem()
    seq = ti.ILQR(dyn, cost, tol=1e-10, line_search=True).solve(x0, U0)
    par = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, time_parallel=True)
    cold = par.solve(x0, U0)
    X0 = seq.X.clone()
    X0[0] = 123.0  # replaced by x0
    warm = par.solve(x0, seq.U, X0=X0)
    assert bool(warm.converged) and int(warm.iterations) <= 1 < int(cold.iterations)
    torch.testing.assert_close(warm.cost, seq.cost, rtol=1e-9, atol=0)
    torch.testing.assert_close(warm.X[0], x0, rtol=0, atol=0)
    args = (x0.expand(3, 2), U0.expand(3, -1, -1))
    batched = par.solve(*args, X0=seq.X.expand(3, -1, -1))
    torch.testing.assert_close(batched.cost, seq.cost.expand(3), rtol=1e-8, atol=0)
    chunked = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, time_parallel=True,
                      memory_budget=1).solve(*args, X0=seq.X.expand(3, -1, -1))
    assert torch.equal(chunked.cost, batched.cost)  # one member per chunk, X0's rows with it


def test_x0_trajectory_is_checked():
    dyn, cost, x0, U0 = pendulum_problem()
    par = ti.ILQR(dyn, cost, time_parallel=True)
    with pytest.raises(ValueError, match=r"X0 must have shape \(N\+1, n\) = \(101, 2\)"):
        par.solve(x0, U0, X0=torch.zeros(100, 2))
    with pytest.raises(ValueError, match="X0 must be finite"):
        par.solve(x0, U0, X0=torch.full((101, 2), float("nan")))
    with pytest.raises(ValueError, match="X0 .* needs time_parallel=True"):
        ti.ILQR(dyn, cost).solve(x0, U0, X0=torch.zeros(101, 2))
