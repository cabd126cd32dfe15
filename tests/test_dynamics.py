"""Discretizations and their Jacobians against central finite differences."""

import math

import pytest
import torch

import torch_ilqr as ti

SYSTEMS = {
    "pendulum": (ti.systems.InvertedPendulum(), 0.05),
    "arm": (ti.systems.TwoLinkArm(), 0.02),
}


def central_differences(step, x, u, eps=1e-6):
    """dF/dx (..., n, n), dF/du (..., n, m) by central differences, column by column."""
    def cols(v, f):
        return torch.stack([(f(v + eps * e) - f(v - eps * e)) / (2 * eps)
                            for e in torch.eye(v.shape[-1])], dim=-1)
    return cols(x, lambda z: step(z, u)), cols(u, lambda w: step(x, w))


def rel_err(a, b):
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-300))


def random_pairs(n, m, shape=(3, 4), seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, n, generator=g), torch.randn(*shape, m, generator=g)


@pytest.mark.parametrize("method", ti.dynamics.METHODS)
@pytest.mark.parametrize("name", list(SYSTEMS))
def test_linearize_matches_finite_differences(name, method):
    system, dt = SYSTEMS[name]
    dyn = ti.discretize(system, dt, method)
    X, U = random_pairs(system.state_dim, system.control_dim)
    traj = dyn.rollout(0.3 * X[:, 0], 0.3 * U)  # (3, 5, n): implicit methods reuse X_{k+1}
    for Xs, Us in ((X, U), (traj, 0.3 * U)):
        A, B = dyn.linearize(Xs, Us)
        A_fd, B_fd = central_differences(dyn.step, Xs[:, :4], Us)
        assert A.shape == (3, 4, system.state_dim, system.state_dim)
        assert rel_err(A, A_fd) < 1e-6 and rel_err(B, B_fd) < 1e-6


@pytest.mark.parametrize("name", ["toy_2_25", "toy_2_26", "step_fn"])
def test_discrete_maps_linearize(name):
    g = torch.Generator().manual_seed(1)
    if name == "toy_2_25":
        dyn = ti.systems.LinearStateQuadraticControl(torch.randn(3, 3, generator=g),
                                                     torch.randn(3, 2, 2, generator=g))
    elif name == "toy_2_26":
        dyn = ti.systems.QuadraticStateLinearControl(torch.randn(3, 3, 3, generator=g),
                                                     torch.randn(3, 2, generator=g))
    else:
        dyn = ti.DiscreteDynamics(lambda x, u: torch.sin(x) * u.sum(-1, keepdim=True) + x ** 3,
                                  state_dim=3, control_dim=2)
    X, U = random_pairs(3, 2)
    A, B = dyn.linearize(X, U)
    A_fd, B_fd = central_differences(dyn.step, X, U)
    assert rel_err(A, A_fd) < 1e-6 and rel_err(B, B_fd) < 1e-6


def test_rk4_chain_rule_equals_autograd_through_the_step():
    dyn = ti.discretize(ti.systems.InvertedPendulum(), 0.1, "rk4")
    x, u = random_pairs(2, 1, shape=(7,))
    A, B = dyn.step_jacobians(x, u)
    A_ad, B_ad = ti.systems.autograd_jacobians(dyn.step, x, u)
    torch.testing.assert_close(A, A_ad, rtol=1e-12, atol=1e-13)
    torch.testing.assert_close(B, B_ad, rtol=1e-12, atol=1e-13)


def test_backward_euler_solves_the_implicit_equation():
    system = ti.systems.TwoLinkArm()
    dyn = ti.discretize(system, 0.05, "backward_euler")
    x, u = random_pairs(4, 2, shape=(16,))
    y = dyn.step(x, u)
    residual = y - x - 0.05 * system(y, u)
    assert float(residual.abs().max()) < 1e-12


def test_rollout_shapes_and_values():
    dyn = ti.discretize(ti.systems.InvertedPendulum(), 0.01, "euler")
    X = dyn.rollout(torch.tensor([math.pi, 0.0]).expand(3, 2), torch.zeros(3, 7, 1))
    assert X.shape == (3, 8, 2)
    torch.testing.assert_close(X[:, -1], torch.tensor([math.pi, 0.0]).expand(3, 2),
                               rtol=0, atol=1e-12)  # hanging down is an equilibrium


@pytest.mark.parametrize("dt,method,match", [
    (0.0, "euler", "dt must be a finite number > 0"),
    (-1.0, "rk4", "dt must be a finite number > 0"),
    (0.1, "midpoint", "method must be one of"),
])
def test_discretize_bad_input(dt, method, match):
    with pytest.raises(ValueError, match=match):
        ti.discretize(ti.systems.InvertedPendulum(), dt, method)


def test_linearize_rejects_mismatched_horizon():
    dyn = ti.discretize(ti.systems.InvertedPendulum(), 0.01, "euler")
    with pytest.raises(ValueError, match="X must have N or N\\+1"):
        dyn.linearize(torch.zeros(2, 9, 2), torch.zeros(2, 5, 1))
