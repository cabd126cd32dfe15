"""Implicit gradients when the cost's dtype differs from x0's: the solver casts the cost to
x0's dtype, and the gradients must still reach the user's own (float32 or float64) tensors."""

import copy

import pytest
import torch

import torch_ilqr as ti
from tests.test_implicit import _loss, _loss_weights
from torch_ilqr.solvers import implicit as implicit

EPS32 = torch.finfo(torch.float32).eps
N = 40


def _gradients(cost_dtype, x_dtype):
    """d loss / d (Q, R, target) of one pendulum solve, the weights held in ``cost_dtype``
    (leaves requiring grad, values exact in float32), x0 and the solve in ``x_dtype``."""
    Q = torch.diag(torch.tensor([0.3, 0.1])).to(cost_dtype).requires_grad_(True)
    R = torch.tensor([[1e-3]]).to(cost_dtype).requires_grad_(True)
    target = torch.tensor([0.25, -0.125]).to(cost_dtype).requires_grad_(True)
    cost = ti.QuadraticCost(Q, R, 0.5 * torch.eye(2, dtype=cost_dtype), target=target)
    dyn = ti.discretize(ti.systems.InvertedPendulum(), 0.05, "euler")
    solver = ti.ILQR(dyn, cost, tol=10 * torch.finfo(x_dtype).eps, line_search=True,
                     max_iter=300)
    res = solver.solve(torch.tensor([0.5, 0.0], dtype=x_dtype), torch.zeros(N, 1, dtype=x_dtype))
    assert bool(res.ok().all()), res.summary()
    leaves = (Q, R, target)
    grads = torch.autograd.grad(_loss(res, _loss_weights(res)), leaves)
    assert all(g.dtype == cost_dtype for g in grads)
    return grads


def test_float32_cost_with_float64_x0_gets_the_float64_gradients():
    # the solve and its adjoint run in float64 on the exact float64 values of the float32
    # weights, as in the all-float64 problem: only the final rounding to float32 differs
    # (half an ulp: relative eps32 / 2 per entry)
    mixed, ref = _gradients(torch.float32, torch.float64), _gradients(torch.float64,
                                                                      torch.float64)
    for g, r in zip(mixed, ref, strict=True):
        assert float(r.abs().max()) > 0
        assert bool(((g.double() - r).abs() <= EPS32 * r.abs()).all()), (g, r)


def test_float64_cost_with_float32_x0_gets_the_float32_gradients():
    # the solve runs in float32 on the float32 values of the float64 weights, as in the
    # all-float32 problem; the gradient sums over N steps may add in another order (the cast
    # weights enter the graph through their copies): |Δ| <= N eps32 max|g|
    mixed, ref = _gradients(torch.float64, torch.float32), _gradients(torch.float32,
                                                                      torch.float32)
    for g, r in zip(mixed, ref, strict=True):
        scale = float(r.abs().max())
        assert scale > 0
        assert float((g - r.double()).abs().max()) <= N * EPS32 * scale, (g, r)


def test_a_cast_that_loses_the_graph_raises_instead_of_zero_gradients(monkeypatch):
    Q = torch.eye(2, dtype=torch.float32, requires_grad=True)
    cost = ti.QuadraticCost(Q, torch.eye(1, dtype=torch.float32), torch.eye(2))
    # the cast as it was: a deep copy (new leaves, cut from the user's tensors), then .to
    monkeypatch.setattr(ti.QuadraticCost, "like",
                        lambda self, x: copy.deepcopy(self).to(dtype=x.dtype))
    with pytest.raises(RuntimeError, match="cut a tensor requiring grad from its graph"):
        implicit.cost_like(cost, torch.zeros(2, dtype=torch.float64))
