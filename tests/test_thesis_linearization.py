"""The thesis-linearization ablation in the library: it steps as the wrapped dynamics but
linearizes as A_k = I + dt f_x(x_k, u_k), B_k = f_u (no dt), against the model's Jacobians."""

import torch

import torch_ilqr as ti
from torch_ilqr.dynamics.thesis import ThesisLinearization


def test_steps_as_the_inner_dynamics_and_linearizes_without_dt_on_b():
    torch.manual_seed(0)
    problem = ti.problems.burgers(n=12, m=2, horizon=5)
    inner = problem.dynamics
    abl = ThesisLinearization(inner)
    x, u = 0.1 * torch.randn(3, 12), torch.randn(3, 2)
    assert torch.equal(abl.step(x, u), inner.step(x, u))
    A, B = abl.step_jacobians(x, u)
    fx, fu = problem.system.jacobians(x, u)
    eps = torch.finfo(x.dtype).eps  # one rounding of I + dt·f_x
    torch.testing.assert_close(A, torch.eye(12) + inner.dt * fx, rtol=0, atol=4 * eps)
    torch.testing.assert_close(B, fu, rtol=0, atol=0)
    assert isinstance(abl.select(torch.tensor([0])), ThesisLinearization)
