"""Closed-loop rollouts of time-varying affine policies (torch_ilqr.control.rollout)."""

import pytest
import torch

import torch_ilqr as ti
from tests.beyond_helpers import lq_problem, one_thread, smooth_perturbations, tiny_burgers_solution  # noqa: F401 (autouse)
from torch_ilqr.control.rollout import AffinePolicy, simulate


def test_open_loop_policy_is_the_plain_rollout():
    fom, rom, res = tiny_burgers_solution()
    out = simulate(fom.dynamics, fom.x0, AffinePolicy(res.U), cost=fom.cost)
    X = fom.dynamics.rollout(fom.x0, res.U)
    assert torch.equal(out.X[0], X) and torch.equal(out.U[0], res.U)
    torch.testing.assert_close(out.cost[0], fom.cost.evaluate(X[None], res.U[None])[0],
                               rtol=1e-14, atol=0)
    assert out.finite.all() and int(out.blowup_step[0]) == -1


def test_feedback_without_disturbance_reproduces_the_nominal_rom_trajectory():
    fom, rom, res = tiny_burgers_solution()
    policy = AffinePolicy.from_trajectory(rom.dynamics, rom.cost, res.X, res.U)
    assert policy.K.shape == (1, 40, 5, 3) and float(policy.K.abs().max()) > 1e-3
    out = simulate(rom.dynamics, rom.x0, policy, cost=rom.cost)
    torch.testing.assert_close(out.X[0], res.X, rtol=0, atol=1e-10)
    torch.testing.assert_close(out.U[0], res.U, rtol=0, atol=1e-10)
    torch.testing.assert_close(out.cost[0], res.cost, rtol=1e-10, atol=0)


def test_tvlqr_feedback_is_optimal_for_any_initial_state_of_an_lq_problem():
    """Linear dynamics, quadratic cost: u = ū + K (x − x̄) about the optimum from x0 is the
    optimal closed loop from every x0 + δ, so it must match iLQR (= LQR) solved from there."""
    dyn, cost, x0 = lq_problem(n=3, m=2, seed=0)
    N = 12
    res = ti.ILQR(dyn, cost, tol=1e-12).solve(x0, torch.zeros(N, 2))
    policy = AffinePolicy.from_trajectory(dyn, cost, res.X, res.U)
    g = torch.Generator().manual_seed(1)
    starts = x0 + torch.randn(6, 3, generator=g)
    out = simulate(dyn, starts, policy, cost=cost)
    best = ti.ILQR(dyn, cost, tol=1e-12).solve(starts, torch.zeros(N, 2))
    torch.testing.assert_close(out.U, best.U, rtol=0, atol=1e-9)
    torch.testing.assert_close(out.cost, best.cost, rtol=1e-10, atol=0)
    opened = simulate(dyn, starts, AffinePolicy(res.U), cost=cost)
    assert (opened.cost > out.cost + 1e-3).all()


def test_feedback_beats_open_loop_on_the_fom_under_disturbances():
    """ROM gains acting on Wᵀx of the full model, 8 seeds of smooth initial-state
    perturbations and actuator noise: feedback lowers the FOM cost on 7 of the 8 seeds (the
    gains are LQR gains of the ROM, not of the FOM: no seed-wise guarantee) and the median by
    more than 5 %."""
    fom, rom, res = tiny_burgers_solution()
    x0 = fom.x0 + smooth_perturbations(fom.system.nodes, 8, 0.1, seed=0)
    noise = 0.01 * torch.randn(8, 40, 5, generator=torch.Generator().manual_seed(1))
    policy = AffinePolicy.from_trajectory(rom.dynamics, rom.cost, res.X, res.U)
    fb = simulate(fom.dynamics, x0, policy, observe=rom.system.restrict, noise=noise,
                  cost=fom.cost)
    ol = simulate(fom.dynamics, x0, AffinePolicy(res.U), noise=noise, cost=fom.cost)
    assert fb.finite.all() and ol.finite.all()
    assert int((fb.cost < ol.cost).sum()) == 7
    assert float(fb.cost.median()) < 0.95 * float(ol.cost.median())


def test_noise_is_added_to_the_applied_control_and_charged():
    dyn, cost, x0 = lq_problem(n=2, m=1, seed=2)
    U = torch.zeros(5, 1)
    w = torch.arange(5.0).reshape(5, 1)
    out = simulate(dyn, x0, AffinePolicy(U), noise=w, cost=cost)
    assert torch.equal(out.U[0], w)
    torch.testing.assert_close(out.X[0], dyn.rollout(x0, w), rtol=0, atol=0)
    torch.testing.assert_close(out.cost[0], cost.evaluate(out.X, w[None])[0], rtol=0, atol=0)


@pytest.mark.parametrize("block", [None, 1, 3])  # None: one block; else states per block
def test_a_blow_up_is_reported_as_inf_cost_with_its_step(block, monkeypatch):
    if block is not None:
        monkeypatch.setattr(ti.rollout, "BLOCK_ENTRIES", 2 * block)  # B = 2, n = 1
    dyn = ti.DiscreteDynamics(lambda x, u: 1e200 * x + u, state_dim=1, control_dim=1)
    cost = ti.QuadraticCost(torch.eye(1), torch.eye(1), torch.eye(1))
    out = simulate(dyn, torch.tensor([[1.0], [0.0]]), AffinePolicy(torch.zeros(4, 1)),
                   cost=cost)
    assert out.finite.tolist() == [False, True]
    assert out.blowup_step.tolist() == [2, -1]
    assert out.cost[0] == float("inf") and out.cost[1] == 0.0


def test_shared_policy_broadcasts_over_a_batch_of_initial_states():
    dyn, cost, x0 = lq_problem(n=2, m=1, seed=3)
    policy = AffinePolicy(torch.zeros(4, 1), torch.zeros(5, 2), torch.ones(4, 1, 2))
    out = simulate(dyn, torch.stack([x0, -x0, 2 * x0]), policy)
    assert out.X.shape == (3, 5, 2) and out.U.shape == (3, 4, 1) and out.cost is None
    torch.testing.assert_close(out.X[1], -out.X[0], rtol=0, atol=1e-14)


@pytest.mark.parametrize("kwargs,match", [
    ({"U": torch.zeros(4, 1), "K": torch.zeros(4, 1, 2)}, "K and Z"),
    ({"U": torch.zeros(4, 1), "Z": torch.zeros(5, 2), "K": torch.zeros(3, 1, 2)}, "K must"),
    ({"U": torch.zeros(4, 1), "Z": torch.zeros(7, 2), "K": torch.zeros(4, 1, 2)}, "Z must"),
    ({"U": torch.zeros(2, 4, 1), "Z": torch.zeros(3, 5, 2), "K": torch.zeros(4, 1, 2)},
     "batch sizes"),
    ({"U": torch.zeros(4)}, "U must"),
])
def test_policy_rejects_inconsistent_shapes(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AffinePolicy(**kwargs)


def test_simulate_rejects_bad_inputs():
    dyn, cost, x0 = lq_problem(n=2, m=1, seed=4)
    policy = AffinePolicy(torch.zeros(4, 1))
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\)"):
        simulate(dyn, torch.zeros(3), policy)
    with pytest.raises(ValueError, match=r"noise must have shape \(4, 1\)"):
        simulate(dyn, x0, policy, noise=torch.zeros(5, 1))
    with pytest.raises(ValueError, match="different batch sizes"):
        simulate(dyn, torch.zeros(3, 2), policy, noise=torch.zeros(2, 4, 1))
    with pytest.raises(ValueError, match="m = 2 controls"):
        simulate(dyn, x0, AffinePolicy(torch.zeros(4, 2)))


def test_simulate_of_a_descriptor_model_matches_its_rollout():
    """simulate passes the earlier states to an implicit descriptor step (its Newton start);
    an open-loop simulate equals the rollout to the Newton tolerance."""
    p = ti.problems.burgers(n=300, m=3, horizon=30, input_matrix="galerkin", sparse=True)
    assert p.dynamics.accepts_history
    U = 0.1 * torch.ones(30, 3)
    X = p.dynamics.rollout(p.x0, U)
    roll = ti.simulate(p.dynamics, p.x0, ti.AffinePolicy(U))
    torch.testing.assert_close(roll.X[0], X, rtol=0, atol=1e-9)
    plain = [p.x0]
    for k in range(30):
        plain.append(p.dynamics.step(plain[-1], U[k]))
    torch.testing.assert_close(roll.X[0], torch.stack(plain), rtol=0, atol=1e-9)
    dense = ti.problems.burgers(n=300, m=3, horizon=30, input_matrix="galerkin", sparse=False)
    assert not dense.dynamics.accepts_history
