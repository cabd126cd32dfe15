"""Implicit gradients through solves with an AutodiffCost: the adjoint uses the cost's exact
Hessian (by autograd), and the cost's own tensors (an nn.Module cost's parameters,
running_params, terminal_params) carry gradients."""

import pytest
import torch
from torch import nn

import torch_ilqr as ti
from tests.test_implicit import TOL, _loss, _loss_weights, check_fd
from torch_ilqr import problems


class _Swing(nn.Module):
    """ℓ = w₀ (1 − cos(x₁ − r₁)) + w₁ (x₂ − r₂)² + ρ u² with a per-step reference r (B, N, 2)
    (a running_param), or its residual form for hessian="gauss_newton"."""

    def __init__(self, residual=False):
        super().__init__()
        self.w = nn.Parameter(torch.tensor([0.3, 0.05], dtype=torch.float64))
        self.rho = nn.Parameter(torch.tensor(1e-2, dtype=torch.float64))
        self.residual = residual

    def forward(self, x, u, ref):
        d = x - ref
        if self.residual:
            return torch.stack([self.w[0].sqrt() * 2.0 * torch.sin(0.5 * d[..., 0]),
                                self.w[1].sqrt() * d[..., 1], self.rho.sqrt() * u[..., 0]], -1)
        return (self.w[0] * (1.0 - torch.cos(d[..., 0])) + self.w[1] * d[..., 1] ** 2
                + self.rho * u[..., 0] ** 2)


def _problem(hessian="exact"):
    p = problems.pendulum(horizon=40, dt=0.025, r=1e-2, method="rk4")
    N = p.horizon
    ref = (0.05 * torch.linspace(0, 1, N, dtype=torch.float64)[:, None]
           * torch.tensor([1.0, -1.0], dtype=torch.float64)).expand(1, N, 2).clone()
    ref.requires_grad_(True)
    xf = torch.tensor([[0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    run = _Swing(residual=hessian == "gauss_newton")
    gn = hessian == "gauss_newton"

    def terminal(x, target):
        d = x - target
        return d if gn else (d * d).sum(-1)
    cost = ti.AutodiffCost(run, terminal, hessian=hessian, running_params=(ref,),
                           terminal_params=(xf,))
    return p, cost, run, ref, xf


@pytest.mark.parametrize("hessian", ["exact", "gauss_newton"])
def test_autodiff_cost_fd_x0_weights_reference_and_target(hessian):
    """x0, the module's weights w and ρ, the running reference and the terminal target against
    central differences of polished re-solves (rtol 1e-7).  With hessian="gauss_newton" the
    solver iterates with 2 JᵀJ; the adjoint still needs the exact Hessian of |r|².  Gauss–Newton
    converges linearly (10 polishing steps leave U changing by 3e-10 per step): 60 here."""
    p, cost, run, ref, xf = _problem(hessian)
    solver = ti.ILQR(p.dynamics, cost, **TOL)
    check_fd(solver, p.x0, p.zero_controls(), [run.w, run.rho, ref, xf],
             polish=60 if hessian == "gauss_newton" else 10)


def test_autodiff_from_quadratic_equals_quadratic_cost():
    """AutodiffCost.from_quadratic gives the QuadraticCost's gradients (rtol 1e-9)."""
    p = problems.pendulum(horizon=30, dt=0.025, r=1e-2, method="euler")
    x0 = p.x0.clone().requires_grad_(True)
    grads = []
    for cost in (p.cost, ti.AutodiffCost.from_quadratic(p.cost)):
        res = ti.ILQR(p.dynamics, cost, **TOL).solve(x0, p.zero_controls())
        grads.append(torch.autograd.grad(_loss(res, _loss_weights(res)), x0)[0])
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-9, atol=1e-12)
