"""iLQR against Chapter 2: Proposition 1, Sections 2.4.1-2.4.2, batching, divergence."""

import importlib

import pytest
import torch

import torch_ilqr as ti
from tests.conftest import DEVICES, linear_dynamics, random_controllable


@pytest.mark.parametrize("n,m,seed", [(2, 1, 0), (4, 2, 1), (6, 3, 2)])
def test_proposition_1_lti_converges_in_one_iteration_to_lqr(n, m, seed):
    A, B = random_controllable(n, m, seed)
    g = torch.Generator().manual_seed(seed)
    L = torch.randn(n, n, generator=g)
    Q, R, Qf, N = L @ L.T / n, 0.5 * torch.eye(m), 3.0 * torch.eye(n), 15
    x0 = torch.randn(n, generator=g)
    U0 = torch.randn(N, m, generator=g)  # any initial control
    cost = ti.QuadraticCost(Q, R, Qf)
    res = ti.ILQR(linear_dynamics(A, B), cost, tol=1e-12).solve(x0, U0)
    _, U_lqr = ti.lqr(A, B, Q, R, Qf, N).rollout(x0)
    assert res.converged and int(res.iterations) == 2  # iteration 2 only confirms iteration 1
    torch.testing.assert_close(res.U, U_lqr, rtol=0, atol=1e-10)
    one = ti.ILQR(linear_dynamics(A, B), cost, max_iter=1).solve(x0, U0)
    torch.testing.assert_close(one.U, U_lqr, rtol=0, atol=1e-10)
    torch.testing.assert_close(res.cost_history[1], res.cost_history[2], rtol=1e-13, atol=0)


def test_section_2_4_1_zero_control_is_a_fixed_point():
    """Eq. (2.25): B_k = (B+Bᵀ)u = 0 at u = 0, so iLQR stops at once, not at the optimum."""
    toy = ti.systems.LinearStateQuadraticControl(0.9 * torch.eye(2), torch.stack(
        [torch.tensor([[1.0, 0.2], [0.2, 0.5]]), torch.tensor([[0.3, 0.0], [0.0, 1.0]])]))
    cost = ti.QuadraticCost(torch.zeros(2, 2), 0.01 * torch.eye(2), torch.eye(2),
                            target=torch.tensor([1.0, 1.0]))
    x0, N = torch.zeros(2), 10
    solver = ti.ILQR(toy, cost, tol=1e-7, line_search=True)
    zero = solver.solve(x0, torch.zeros(N, 2))
    assert zero.converged and int(zero.iterations) == 1
    assert torch.equal(zero.U, torch.zeros(N, 2))
    torch.testing.assert_close(zero.cost, torch.tensor(2.0), rtol=1e-14, atol=0)
    g = torch.Generator().manual_seed(0)
    rand = solver.solve(x0, 0.3 * torch.randn(4, N, 2, generator=g))
    assert rand.converged.all()
    assert float(rand.cost.min()) < 0.05 < 2.0  # a random start reaches a far lower cost


def test_section_2_4_2_as_printed_stalls_after_one_step():
    """Eq. (2.26), Q = 0, x0 = 0, U0 = 0.  The thesis's Proposition 2 says iteration i updates
    u_{N-i}, needing >= N iterations.  In fact A_k = (A+Aᵀ) x_k stays 0 at every k < N after
    iteration 1 (only x_N moved), so iteration 2 repeats iteration 1: iLQR converges in two
    passes with only u_{N-1} nonzero, at a cost a random start beats."""
    toy = ti.systems.QuadraticStateLinearControl(torch.tensor([[0.5]]), torch.tensor([[1.0]]))
    cost = ti.QuadraticCost(torch.zeros(1, 1), 0.1 * torch.eye(1), torch.eye(1),
                            target=torch.tensor([2.0]))
    N = 10
    res = ti.ILQR(toy, cost, tol=1e-12).solve(torch.zeros(1), torch.zeros(N, 1))
    assert res.converged and int(res.iterations) == 2
    assert torch.equal(res.U[:-1], torch.zeros(N - 1, 1))
    # u_{N-1} = (BᵀQfB + R)⁻¹ BᵀQf x* = 2 / 1.1
    torch.testing.assert_close(res.U[-1, 0], torch.tensor(2.0 / 1.1), rtol=1e-14, atol=0)
    g = torch.Generator().manual_seed(1)
    rand = ti.ILQR(toy, cost, tol=1e-12, line_search=True).solve(
        torch.zeros(1), 0.5 * torch.randn(16, N, 1, generator=g))
    assert float(rand.cost.min()) < float(res.cost) - 0.05


def test_section_2_4_2_with_bilinear_coupling_needs_at_least_N_iterations():
    """x_{k+1} = a x² + b u + d x u: f_x = 2a x + d u is nonzero where u moved, so iteration i
    updates exactly u_{N-i} (and later ones) from zero: the cascade of Proposition 2."""
    N = 10
    toy = ti.systems.QuadraticStateLinearControl(torch.tensor([[0.5]]), torch.tensor([[1.0]]),
                                                 D=torch.tensor([[1.0]]))
    cost = ti.QuadraticCost(torch.zeros(1, 1), 0.1 * torch.eye(1), torch.eye(1),
                            target=torch.tensor([2.0]))
    for i in range(1, N + 1):
        res = ti.ILQR(toy, cost, tol=1e-12, max_iter=i).solve(torch.zeros(1), torch.zeros(N, 1))
        moved = (res.U[:, 0] != 0).nonzero().flatten().tolist()
        assert moved == list(range(N - i, N)), (i, moved)
    full = ti.ILQR(toy, cost, tol=1e-6).solve(torch.zeros(1), torch.zeros(N, 1))
    assert full.converged and int(full.iterations) >= N


def test_batch_equals_separate_solves():
    from tests.conftest import pendulum_problem

    dyn, cost, x0, _ = pendulum_problem(N=60, dt=1.0 / 60)
    g = torch.Generator().manual_seed(0)
    U0 = 2.0 * torch.randn(64, 60, 1, generator=g)
    solver = ti.ILQR(dyn, cost, tol=1e-8, max_iter=60, line_search=True)
    batch = solver.solve(x0, U0)
    assert batch.converged.sum() >= 60
    for i in range(64):
        one = solver.solve(x0, U0[i])
        torch.testing.assert_close(batch.U[i], one.U, rtol=0, atol=1e-10)
        torch.testing.assert_close(batch.cost[i], one.cost, rtol=1e-10, atol=0)
        assert int(batch.iterations[i]) == int(one.iterations)
        assert int(batch.status[i]) == int(one.status)


def _exp_dynamics():
    """x_{k+1} = x_k + exp(u_k) − 1: a full Gauss–Newton step to a far target overflows."""
    return ti.DiscreteDynamics(lambda x, u: x + torch.expm1(u), state_dim=1, control_dim=1)


def test_nonfinite_rollout_stops_only_that_member():
    cost = ti.QuadraticCost(torch.zeros(1, 1), 1e-3 * torch.eye(1), torch.eye(1))
    x0 = torch.tensor([[-1.0], [-1e5]])
    res = ti.ILQR(_exp_dynamics(), cost, tol=1e-9, max_iter=100).solve(x0, torch.zeros(10, 1))
    assert res.statuses() == [ti.Status.CONVERGED, ti.Status.DIVERGED]
    assert int(res.iterations[1]) == 1
    assert torch.isfinite(res.X).all() and torch.isfinite(res.cost).all()
    torch.testing.assert_close(res.X[1, 0], x0[1])  # the last finite iterate: the initial one
    robust = ti.ILQR(_exp_dynamics(), cost, tol=1e-9, max_iter=200, line_search=True).solve(
        x0, torch.zeros(10, 1))
    assert not (robust.status == int(ti.Status.DIVERGED)).any()
    assert (robust.cost_history.diff(dim=0) <= 0).all()  # never accepts an increase


def test_line_search_is_monotone_and_reaches_lower_or_equal_cost():
    from tests.conftest import pendulum_problem

    dyn, cost, x0, U0 = pendulum_problem(method="rk4")
    g = torch.Generator().manual_seed(3)
    U0 = 5.0 * torch.randn(16, *U0.shape, generator=g)
    res = ti.ILQR(dyn, cost, tol=1e-9, line_search=True).solve(x0, U0)
    assert (res.cost_history.diff(dim=0) <= 0).all()
    assert res.converged.all()


def test_result_shapes_batched_and_unbatched():
    from tests.conftest import pendulum_problem

    dyn, cost, x0, U0 = pendulum_problem(N=20, dt=0.05)
    solver = ti.ILQR(dyn, cost, max_iter=3)
    one = solver.solve(x0, U0)
    assert one.X.shape == (21, 2) and one.U.shape == (20, 1) and one.cost.shape == ()
    assert one.K.shape == (20, 1, 2) and one.k.shape == (20, 1)
    assert one.cost_history.shape == (int(one.iterations) + 1,)
    many = solver.solve(x0.expand(5, 2), U0)
    assert many.X.shape == (5, 21, 2) and many.cost.shape == (5,)
    assert many.K.shape == (5, 20, 1, 2) and many.status.shape == (5,)
    assert many.cost_history.shape[1] == 5
    assert one.statuses()[0] is ti.Status.MAX_ITER and "max_iter" in ti.Status.MAX_ITER.message


def test_memory_budget_chunks_equal_one_batch():
    from tests.conftest import pendulum_problem

    dyn, cost, x0, _ = pendulum_problem(N=40, dt=0.025)
    U0 = torch.randn(10, 40, 1, generator=torch.Generator().manual_seed(5))
    whole = ti.ILQR(dyn, cost, tol=1e-8, line_search=True).solve(x0, U0)
    solver = ti.ILQR(dyn, cost, tol=1e-8, line_search=True, memory_budget=1)
    per = solver.bytes_per_member(40)
    solver.memory_budget = 3 * per  # chunks of 3, 3, 3, 1 members
    assert solver.chunk_size(40) == 3
    chunked = solver.solve(x0, U0)
    torch.testing.assert_close(chunked.U, whole.U, rtol=0, atol=1e-12)
    torch.testing.assert_close(chunked.cost, whole.cost, rtol=1e-14, atol=0)
    assert torch.equal(chunked.iterations, whole.iterations)
    assert chunked.cost_history.shape == whole.cost_history.shape
    with pytest.raises(ValueError, match="memory_budget must be > 0"):
        ti.ILQR(dyn, cost, memory_budget=0)


def test_multistart_keeps_the_best_of_the_batch():
    from tests.conftest import pendulum_problem

    dyn, cost, x0, U0 = pendulum_problem(N=50, dt=0.02)
    solver = ti.ILQR(dyn, cost, tol=1e-8, line_search=True)
    best, index, batch = ti.multistart(solver, x0, U0, 6, scale=3.0,
                                       generator=torch.Generator().manual_seed(0))
    assert batch.cost.shape == (7,) and torch.equal(batch.U[0], solver.solve(x0, U0).U)
    assert float(best.cost) == float(batch.cost[batch.converged].min())
    torch.testing.assert_close(best.U, batch.U[index])


@pytest.mark.parametrize("device", DEVICES)
def test_float32_solves_with_looser_tolerance(device):
    from tests.conftest import pendulum_problem

    dyn, cost, x0, U0 = pendulum_problem()
    ref = ti.ILQR(dyn, cost, tol=1e-6).solve(x0, U0)
    res = ti.ILQR(dyn.to(device), cost.to(device), tol=1e-4).solve(
        x0.to(device, torch.float32), U0.to(device, torch.float32))
    assert res.X.dtype == torch.float32 and res.X.device.type == device
    assert res.converged
    torch.testing.assert_close(res.cost.double().cpu(), ref.cost, rtol=1e-3, atol=0)
    torch.testing.assert_close(res.U.double().cpu(), ref.U, rtol=0, atol=2e-2)


@pytest.mark.parametrize("method", ["euler", "backward_euler"])
def test_per_step_jacobian_path_equals_the_precomputed_one(method, monkeypatch):
    """Above AUGMENT_ALL_MAX_ENTRIES the backward pass augments and the forward pass forms the
    closed-loop predictions step by step: the same iterates as the all-steps path."""
    p = ti.problems.pendulum(method=method, horizon=40)
    x0 = p.x0 + torch.tensor([[0.0, 0.0], [0.1, -0.2]])
    solve = lambda: ti.ILQR(p.dynamics, p.cost, tol=1e-10, line_search=True).solve(  # noqa: E731
        x0, p.zero_controls())
    ref = solve()
    monkeypatch.setattr(importlib.import_module("torch_ilqr.lq.riccati"), "AUGMENT_ALL_MAX_ENTRIES",
                        0)
    got = solve()
    torch.testing.assert_close(got.cost, ref.cost, rtol=1e-12, atol=0)
    torch.testing.assert_close(got.U, ref.U, rtol=1e-10, atol=1e-12)
    assert torch.equal(got.iterations, ref.iterations) and torch.equal(got.status, ref.status)
