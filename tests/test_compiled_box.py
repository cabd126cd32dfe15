"""The compiled box-DDP backward pass (``lq.compiled_box`` through
``ControlBounds.compiled_backward``) against the batched torch sweep (``riccati._backward(...,
"torch")``, independent code: box_qp + free_solve + augmented products) on random LTV
problems, and bounded solves with either backward pass."""

import math

import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.riccati import Jacobians, _backward
from torch_ilqr.solvers.bounds import ControlBounds

pytestmark = pytest.mark.skipif(not compiled_lq.available(), reason="numba not installed")


def _random_problem(m: int, seed: int, B: int = 6, N: int = 15, n: int = 3):
    gen = torch.Generator().manual_seed(seed)

    def randn(*shape):
        return torch.randn(*shape, generator=gen, dtype=torch.float64)

    A = torch.eye(n) + 0.3 * randn(B, N, n, n)
    Bu = randn(B, N, n, m)
    Mq, Mr = randn(n, n), randn(m, m)
    cost = ti.QuadraticCost(Mq @ Mq.T / n, Mr @ Mr.T / m + 0.1 * torch.eye(m), torch.eye(n),
                            target=randn(n))
    lower = -0.5 - torch.rand(B, N, m, generator=gen, dtype=torch.float64)
    upper = 0.5 + torch.rand(B, N, m, generator=gen, dtype=torch.float64)
    lower[:, ::4, 0] = -math.inf  # some entries unbounded
    U = lower.clamp(min=-2.0) + (upper - lower.clamp(min=-2.0)) * torch.rand(
        B, N, m, generator=gen, dtype=torch.float64)
    X = randn(B, N + 1, n)
    mu = torch.rand(B, generator=gen, dtype=torch.float64)
    mu[0] = 0.0
    return Jacobians(A, Bu), X, U, cost, ControlBounds(lower, upper), mu


@pytest.mark.parametrize("m", [1, 2, 3])
@pytest.mark.parametrize("shifted", [False, True])
def test_compiled_box_backward_matches_the_torch_sweep(m, shifted):
    """Gains, model terms and flags agree.  Tolerance: both evaluate the same recursion in
    float64 in different summation orders, 15 steps of products of O(1) conditioned
    matrices: 1e-9 relative to the largest entry (measured ~1e-14)."""
    jac, X, U, cost, box, mu = _random_problem(m, seed=10 + m)
    mu = mu if shifted else None
    fast = box.compiled_backward(jac, X, U, cost, mu, "auto")
    ref = _backward(jac, X, U, cost, mu, box, "torch")
    assert fast is not None
    assert bool((fast.ok == ref.ok).all()) and bool(ref.ok.all())
    assert bool((fast.finite == ref.finite).all())
    scale = float(ref.G.abs().max())
    torch.testing.assert_close(fast.G, ref.G, rtol=0, atol=1e-9 * scale)
    for a, b in ((fast.d1, ref.d1), (fast.d2, ref.d2)):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9 * float(b.abs().max()))
    clamped = fast.G[..., 0].eq(box.lower - U) | fast.G[..., 0].eq(box.upper - U)
    assert bool(clamped.any())  # the test exercises active bounds


def test_compiled_box_backward_flags_an_indefinite_block():
    """A member whose shifted Q_uu is not positive definite gets ok = False and zero gains,
    as in the compiled unbounded sweep; the torch sweep flags it too.  (A quadratic cost
    keeps Q_uu positive definite: a negative shift −1.5 tr(Q_uu)/2 < −λ_min makes it
    indefinite, for member 1 only.)"""
    jac, X, U, cost, box, mu = _random_problem(2, seed=3)
    mu = torch.zeros_like(mu)
    mu[1] = -1.5
    fast = box.compiled_backward(jac, X, U, cost, mu, "auto")
    ref = _backward(jac, X, U, cost, mu, box, "torch")
    expected = torch.ones_like(ref.ok)
    expected[1] = False
    assert bool((ref.ok == expected).all()) and bool((fast.ok == expected).all())
    assert bool((fast.G[1] == 0).all())
    torch.testing.assert_close(fast.G[2:], ref.G[2:], rtol=0,
                               atol=1e-9 * float(ref.G[2:].abs().max()))


def test_compiled_box_backward_declines_what_it_does_not_cover():
    jac, X, U, cost, box, _ = _random_problem(1, seed=4)
    assert box.compiled_backward(jac, X, U, cost, None, "torch") is None
    auto = ti.AutodiffCost.from_quadratic(cost)
    assert box.compiled_backward(jac, X, U, auto, None, "auto") is None


@pytest.mark.parametrize("m_problem", ["pendulum", "arm"])
def test_bounded_solves_agree_with_either_backward_pass(m_problem):
    """ILQR with bounds, backward="auto" (compiled) vs "torch": same iterations and statuses,
    U to 1e-10 · u_max, J to 1e-12 relative (the gains agree to rounding; the line search's
    accept test then decides identically)."""
    torch.manual_seed(0)
    if m_problem == "pendulum":
        p = ti.problems.pendulum(horizon=60)
        u_max = torch.tensor([4.0])
    else:
        p = ti.problems.two_link_arm(horizon=40)
        u_max = torch.tensor([0.5, 0.3])
    x0 = p.x0 + 0.05 * torch.randn(4, p.x0.shape[-1])
    U0 = (0.5 * torch.randn(4, p.horizon, u_max.numel())).clamp(-u_max, u_max)
    res = {b: ti.ILQR(p.dynamics, p.cost, tol=1e-10, line_search=True, max_iter=300,
                      u_lower=-u_max, u_upper=u_max, backward=b).solve(x0, U0)
           for b in ("auto", "torch")}
    a, b = res["auto"], res["torch"]
    assert bool((a.iterations == b.iterations).all()) and bool((a.status == b.status).all())
    torch.testing.assert_close(a.U, b.U, rtol=0, atol=1e-10 * float(u_max.max()))
    torch.testing.assert_close(a.cost, b.cost, rtol=1e-12, atol=0)
    assert bool((a.U.abs() <= u_max).all())
