"""Bad input gets a ValueError that names the argument and the expected shape or property."""

import math

import pytest
import torch

import torch_ilqr as ti
from tests.conftest import pendulum_problem


@pytest.mark.parametrize("kwargs,match", [
    (dict(R=torch.zeros(1, 1)), "R must be symmetric positive definite"),
    (dict(R=torch.tensor([[1.0, 0.5], [0.0, 1.0]])), "R must be symmetric"),
    (dict(Q=-torch.eye(2)), "Q must be symmetric positive semidefinite"),
    (dict(Qf=torch.tensor([[1.0, 1.0], [0.0, 1.0]])), "Qf must be symmetric"),
    (dict(Qf=torch.eye(3)), r"Qf has shape \(3, 3\) but Q has shape \(2, 2\) \(n = 2 states\): "
                            r"expected \(2, 2\) or \(B, 2, 2\)"),
    (dict(target=torch.zeros(3)), r"target has shape \(3,\) but Q has shape \(2, 2\) \(n = 2 "
                                  r"states\): expected \(2,\) or \(B, 2\)"),
    (dict(Q=torch.eye(2).expand(3, 2, 2), target=torch.zeros(4, 2)), "share one batch size"),
    (dict(R=torch.stack([torch.eye(1), -torch.eye(1)])), r"R\[1\] must be symmetric positive"),
    (dict(target=torch.tensor([0.0, math.nan])), "target must be finite"),
    (dict(Q=torch.ones(2, 3)), "Q must be a square matrix"),
])
def test_cost_rejects(kwargs, match):
    args = dict(Q=torch.eye(2), R=torch.eye(1), Qf=torch.eye(2))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        ti.QuadraticCost(**args)


@pytest.mark.parametrize("x0,U0,match", [
    (torch.zeros(3), torch.zeros(10, 1), r"x0 must have shape \(2,\) or \(B, 2\), got \(3,\)"),
    (torch.zeros(2), torch.zeros(10, 2), r"U0 must have shape \(N, 1\) or \(B, N, 1\)"),
    (torch.zeros(4, 2), torch.zeros(3, 10, 1), "x0 and U0 batch sizes differ"),
    (torch.tensor([math.inf, 0.0]), torch.zeros(10, 1), "x0 must be finite"),
    (torch.zeros(2), torch.full((10, 1), math.nan), "U0 must be finite"),
])
def test_solve_rejects(x0, U0, match):
    dyn, cost, _, _ = pendulum_problem(N=10)
    with pytest.raises(ValueError, match=match):
        ti.ILQR(dyn, cost).solve(x0, U0)


def test_solver_rejects_cost_of_other_dimensions_and_bad_options():
    dyn, _, _, _ = pendulum_problem()
    wrong = ti.QuadraticCost(torch.eye(3), torch.eye(1), torch.eye(3))
    with pytest.raises(ValueError, match=r"Q has shape \(3, 3\) but the dynamics have n = 2 "
                                          r"states: expected \(2, 2\)"):
        ti.ILQR(dyn, wrong)
    _, cost, _, _ = pendulum_problem()
    for kwargs, match in [(dict(tol=-1.0), "tol must be >= 0"),
                          (dict(max_iter=0), "max_iter must be >= 1"),
                          (dict(regularization=-1.0), "regularization must be >= 0"),
                          (dict(alphas=(1.0, 2.0)), "alphas must be")]:
        with pytest.raises(ValueError, match=match):
            ti.ILQR(dyn, cost, **kwargs)
    with pytest.raises(ValueError, match="dynamics must be a torch_ilqr.DiscreteDynamics"):
        ti.ILQR(ti.systems.InvertedPendulum(), cost)


def test_discrete_dynamics_rejects_bad_dims():
    with pytest.raises(ValueError, match="state_dim and control_dim must be >= 1"):
        ti.DiscreteDynamics(lambda x, u: x, state_dim=0, control_dim=1)
