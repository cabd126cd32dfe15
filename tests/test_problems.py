"""problems: regrid keeps the cost comparable, balance is the reduction of (A, B, C), and the
least-squares restriction is the Q-orthogonal projection onto range(V)."""

import pytest
import torch

import torch_ilqr as ti


def test_regrid_keeps_the_riemann_sum_cost_comparable():
    fine = ti.problems.burgers(n=12, m=3, horizon=40, dt=0.05)
    coarse = fine.regrid(10)
    assert (coarse.horizon, coarse.dt) == (10, 0.2) and coarse.dynamics.dt == 0.2
    assert coarse.dynamics.method == fine.dynamics.method
    torch.testing.assert_close(coarse.cost.Q, 4.0 * fine.cost.Q, rtol=0, atol=0)
    torch.testing.assert_close(coarse.cost.R, 4.0 * fine.cost.R, rtol=0, atol=0)
    torch.testing.assert_close(coarse.cost.Qf, fine.cost.Qf, rtol=0, atol=0)
    U = 0.01 * torch.ones(1, 40, 3)  # constant controls: the two sums of u'Ru agree exactly
    torch.testing.assert_close(coarse.cost.running(torch.zeros(1, 10, 12), U[:, :10]).sum(),
                               fine.cost.running(torch.zeros(1, 40, 12), U).sum(),
                               rtol=1e-14, atol=0)
    with pytest.raises(ValueError, match="N must be"):
        fine.regrid(0)


def test_balance_is_the_balanced_truncation_of_the_linear_part():
    problem = ti.problems.burgers(n=16, m=2, horizon=5)
    proj = ti.problems.balance(problem, "bt", 3)
    ref = ti.reduction.balanced_truncation(problem.system.A, problem.system.B,
                                           problem.system.C, 3)
    torch.testing.assert_close(torch.as_tensor(proj.singular_values),
                               torch.as_tensor(ref.singular_values), rtol=1e-12, atol=0)
    lq = ti.problems.balance(problem, "lqgbt", 3)
    ref = ti.reduction.lqg_balanced_truncation(problem.system.A, problem.system.B,
                                               problem.system.C, 3, R=problem.cost.R)
    torch.testing.assert_close(torch.as_tensor(lq.singular_values),
                               torch.as_tensor(ref.singular_values), rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="method must be one of"):
        ti.problems.balance(problem, "pod", 3)


def test_least_squares_restriction_is_the_Q_projection_onto_the_basis():
    problem = ti.problems.burgers(n=16, m=2, horizon=5)
    rom = ti.problems.reduce(problem, ti.problems.balance(problem, "bt", 3))
    g = torch.Generator().manual_seed(1)
    Q = torch.diag(torch.rand(16, generator=g) + 0.5)
    x = torch.randn(4, 16, generator=g)
    z = ti.problems.restriction(rom, Q, "least_squares")(x)
    V = rom.system.V
    # normal equations of min_z ||x - V z||_Q: Vᵀ Q (x - V z) = 0
    torch.testing.assert_close((x - z @ V.mT) @ Q @ V, torch.zeros(4, 3), rtol=0, atol=1e-12)
    torch.testing.assert_close(ti.problems.restriction(rom, Q, "galerkin")(x), x @ rom.system.W,
                               rtol=0, atol=0)
    with pytest.raises(ValueError, match="kind must be one of"):
        ti.problems.restriction(rom, Q, "nearest")


def test_mass_weighted_large_scale_setup_reduces_like_the_dense_model():
    kw = dict(n=40, m=2, horizon=5, input_matrix="galerkin", outputs=3, state_cost="mass",
              state_weight=2.0)
    sparse, dense = ti.problems.burgers(**kw, sparse=True), ti.problems.burgers(**kw, sparse=False)
    assert sparse.cost.sparse and sparse.system.output_dim == 3
    proj = ti.problems.balance(dense, "bt", 3)
    rs, rd = ti.problems.reduce(sparse, proj), ti.problems.reduce(dense, proj)
    V = torch.as_tensor(proj.V)
    M = dense.system.M
    torch.testing.assert_close(rs.cost.Q, 2.0 * V.mT @ M @ V, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(rs.cost.Qf, rd.cost.Qf, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(rs.system.A, rd.system.A, rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(rs.x0, rd.x0, rtol=1e-9, atol=1e-12)
    # the same rollout on both full models, and the cost is ∫ z² weighted: xᵀ(2M)x
    U = 0.1 * torch.ones(5, 2)
    Xs, Xd = sparse.dynamics.rollout(sparse.x0, U), dense.dynamics.rollout(dense.x0, U)
    torch.testing.assert_close(Xs, Xd, rtol=1e-9, atol=1e-11)
    J = sparse.cost.evaluate(Xs[None], U[None])
    ref = sum(float(x @ (2.0 * M) @ x) for x in Xs) + 5 * float(U[0] @ U[0]) * 1000.0
    assert abs(float(J) - ref) <= 1e-10 * ref
    with pytest.raises(ValueError, match="state_cost must be one of"):
        ti.problems.burgers(state_cost="l1")


def test_balance_of_the_sparse_model_equals_the_dense_reduction():
    """The sparse descriptor model is balanced from (E, A, F, C) by LR-ADI: same leading Hankel
    values as the dense path, and the same ROM from reduce()."""
    kw = dict(n=400, m=3, horizon=5, input_matrix="galerkin", outputs=4, state_cost="mass",
              viscosity=5e-3)
    sparse, dense = ti.problems.burgers(**kw, sparse=True), ti.problems.burgers(**kw, sparse=False)
    low, ref = ti.problems.balance(sparse, "bt", 5), ti.problems.balance(dense, "bt", 5)
    assert low.solver_info is not None and low.E is not None and low.num_exact == 1
    torch.testing.assert_close(torch.as_tensor(low.singular_values[1:9]),
                               torch.as_tensor(ref.singular_values[1:9]), rtol=1e-6, atol=0)
    rs, rd = ti.problems.reduce(sparse, low), ti.problems.reduce(dense, ref)
    eig = [torch.linalg.eigvals(r.system.A) for r in (rs, rd)]
    key = [e[torch.argsort(e.real * 1e6 + e.imag)] for e in eig]
    torch.testing.assert_close(key[0], key[1], rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(rs.cost.Q.diagonal().sum(), rd.cost.Q.diagonal().sum(),
                               rtol=1e-6, atol=0)
    with pytest.raises(ValueError, match="outputs=p"):
        ti.problems.balance(ti.problems.burgers(n=300, sparse=True, horizon=3), "bt", 3)
