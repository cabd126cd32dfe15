"""Receding-horizon iLQR (torch_ilqr.control.mpc)."""

import pytest
import torch

import torch_ilqr as ti
from tests.beyond_helpers import lq_problem, one_thread, tiny_burgers_solution  # noqa: F401 (autouse)
from torch_ilqr.control.mpc import MPC
from torch_ilqr.control.rollout import AffinePolicy, simulate


def test_interval_n_is_the_open_loop_solve():
    fom, rom, res = tiny_burgers_solution()
    solver = ti.ILQR(rom.dynamics, rom.cost, tol=1e-9)
    out = MPC(solver, 40, observe=rom.system.restrict).run(
        fom.dynamics, fom.x0, rom.zero_controls(), cost=fom.cost)
    assert out.solve_steps.tolist() == [0] and out.solve_times.shape == (1,)
    assert out.iterations.tolist() == [[int(res.iterations)]]
    opened = simulate(fom.dynamics, fom.x0, AffinePolicy(res.U), cost=fom.cost)
    torch.testing.assert_close(out.rollout.U, opened.U, rtol=0, atol=0)
    torch.testing.assert_close(out.rollout.X, opened.X, rtol=0, atol=0)
    torch.testing.assert_close(out.cost, opened.cost, rtol=0, atol=0)
    torch.testing.assert_close(out.predicted_cost[0], res.cost.reshape(1), rtol=0, atol=0)


def test_on_its_own_model_the_shifted_plan_is_already_optimal():
    """Plant = the controller's ROM: every re-solve starts at the optimum's tail (principle of
    optimality), so it takes one iteration and the closed loop keeps the optimal cost."""
    fom, rom, res = tiny_burgers_solution()
    solver = ti.ILQR(rom.dynamics, rom.cost, tol=1e-9)
    out = MPC(solver, 8).run(rom.dynamics, rom.x0, rom.zero_controls(), cost=rom.cost)
    assert out.solve_steps.tolist() == [0, 8, 16, 24, 32]
    assert out.iterations[1:].flatten().tolist() == [1, 1, 1, 1]
    torch.testing.assert_close(out.cost[0], res.cost, rtol=1e-8, atol=0)
    torch.testing.assert_close(out.rollout.X[0], res.X, rtol=0, atol=1e-6)


def test_lq_mpc_every_step_equals_tvlqr_feedback_under_noise():
    """Linear dynamics: re-solving every step from the noisy state gives u = ū + K (x − x̄),
    the time-varying LQR law, exactly (both are the optimal affine policy of the LQ problem)."""
    dyn, cost, x0 = lq_problem(n=3, m=2, seed=5)
    N = 10
    res = ti.ILQR(dyn, cost, tol=1e-12).solve(x0, torch.zeros(N, 2))
    noise = 0.3 * torch.randn(4, N, 2, generator=torch.Generator().manual_seed(0))
    mpc = MPC(ti.ILQR(dyn, cost, tol=1e-12), 1, feedback=False).run(
        dyn, x0, torch.zeros(N, 2), noise=noise, cost=cost)
    policy = AffinePolicy.from_trajectory(dyn, cost, res.X, res.U)
    fb = simulate(dyn, x0, policy, noise=noise, cost=cost)
    torch.testing.assert_close(mpc.rollout.U, fb.U, rtol=0, atol=1e-9)
    torch.testing.assert_close(mpc.cost, fb.cost, rtol=1e-10, atol=0)
    assert mpc.solve_times.shape == (N,) and mpc.iterations.shape == (N, 4)


def test_mpc_beats_open_loop_on_the_fom_under_actuator_noise():
    """One Gauss-Newton step per re-solve every 10 steps, warm-started from the ROM's optimum:
    lower FOM cost on every noise seed, by > 15 % on average."""
    fom, rom, res = tiny_burgers_solution()
    noise = 0.01 * torch.randn(4, 40, 5, generator=torch.Generator().manual_seed(2))
    mpc = MPC(ti.ILQR(rom.dynamics, rom.cost, tol=1e-6), 10, observe=rom.system.restrict,
              resolve_max_iter=1).run(fom.dynamics, fom.x0, res.U, noise=noise, cost=fom.cost)
    opened = simulate(fom.dynamics, fom.x0, AffinePolicy(res.U), noise=noise, cost=fom.cost)
    assert mpc.rollout.finite.all() and mpc.iterations[1:].eq(1).all()
    assert (mpc.cost < opened.cost).all()
    assert float(mpc.cost.mean()) < 0.85 * float(opened.cost.mean())


def recording_solver(seen: list):
    """An ILQR class that appends every initial guess it is given to ``seen``."""

    class Recording(ti.ILQR):
        def solve(self, x0, U0, **kw):
            seen.append(U0.clone())
            return super().solve(x0, U0, **kw)

    return Recording


def test_fixed_window_is_shifted_and_padded():
    dyn, cost, x0 = lq_problem(n=2, m=1, seed=6)
    seen = []
    Recording = recording_solver(seen)
    N, H, M = 9, 4, 3
    for pad, tail in (("hold", None), ("zero", 0.0)):
        seen.clear()
        out = MPC(Recording(dyn, cost, tol=1e-12), M, horizon=H, pad=pad).run(
            dyn, x0, torch.ones(N, 1))
        assert [u.shape[1] for u in seen] == [4, 4, 3]  # windows of H, cut at the task's end
        assert out.rollout.X.shape == (1, N + 1, 2) and out.cost is None
        second = seen[1][0, :, 0]  # the first plan's steps M..H-1, then one padded step
        expected_tail = second[H - M - 1] if tail is None else torch.tensor(tail)
        assert float(second[-1]) == float(expected_tail)


def test_window_equal_to_interval_holds_the_last_control():
    """M = H: the shifted plan is empty, so the next window starts from the held last control."""
    dyn, cost, x0 = lq_problem(n=2, m=1, seed=9)
    seen = []
    Recording = recording_solver(seen)
    out = MPC(Recording(dyn, cost, tol=1e-12), 3, horizon=3).run(dyn, x0, torch.ones(7, 1))
    assert [u.shape[1] for u in seen] == [3, 3, 1]
    assert all(bool((u == u[:, :1]).all()) for u in seen[1:])  # one held value per window
    assert out.rollout.X.shape == (1, 8, 2) and out.solve_steps.tolist() == [0, 3, 6]


@pytest.mark.parametrize("kwargs,match", [
    ({"interval": 0}, "interval"), ({"interval": 5, "horizon": 3}, "horizon"),
    ({"interval": 2, "pad": "repeat"}, "pad"), ({"interval": 2, "resolve_max_iter": 0},
                                                "resolve_max_iter")])
def test_mpc_rejects_bad_settings(kwargs, match):
    dyn, cost, _ = lq_problem(n=2, m=1, seed=7)
    with pytest.raises(ValueError, match=match):
        MPC(ti.ILQR(dyn, cost), **kwargs)


def test_mpc_run_rejects_bad_shapes():
    dyn, cost, x0 = lq_problem(n=2, m=1, seed=8)
    mpc = MPC(ti.ILQR(dyn, cost), 2)
    with pytest.raises(ValueError, match=r"U0 must have shape \(N, 1\)"):
        mpc.run(dyn, x0, torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\)"):
        mpc.run(dyn, torch.zeros(3), torch.zeros(4, 1))
    with pytest.raises(ValueError, match=r"noise must have shape \(4, 1\)"):
        mpc.run(dyn, x0, torch.zeros(4, 1), noise=torch.zeros(3, 1))


def test_time_parallel_resolves_warm_start_the_shifted_states():
    """A time-parallel resolver gets the plan's shifted states (solve(..., X0=)): on its own
    model the shifted plan is feasible and optimal, so every re-solve takes one iteration (from
    X_k = x0 it would take several) and the closed loop equals the sequential resolver's."""
    fom, rom, res = tiny_burgers_solution()
    seq = MPC(ti.ILQR(rom.dynamics, rom.cost, tol=1e-9), 8).run(
        rom.dynamics, rom.x0, rom.zero_controls(), cost=rom.cost)
    par = MPC(ti.ILQR(rom.dynamics, rom.cost, tol=1e-9, time_parallel=True), 8).run(
        rom.dynamics, rom.x0, rom.zero_controls(), cost=rom.cost)
    assert par.iterations[1:].flatten().tolist() == [1, 1, 1, 1]
    torch.testing.assert_close(par.cost, seq.cost, rtol=1e-8, atol=0)
    torch.testing.assert_close(par.rollout.U, seq.rollout.U, rtol=0, atol=1e-6)
