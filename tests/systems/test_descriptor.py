"""Sparse descriptor form of Burgers: agreement with the dense model, O(n) memory, steps."""

import numpy as np
import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.systems.burgers import DENSE_LIMIT, Burgers, DenseLimitError
from torch_ilqr.systems.descriptor import CyclicTridiagonal

F64 = torch.float64


def _randn(*shape, seed=0):
    return torch.randn(*shape, dtype=F64, generator=torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module")
def pair():
    return Burgers(101), Burgers(101, sparse=True)


def _rel(a, b):
    return float((a - b).abs().max() / b.abs().max())


def test_rhs_forward_jacobian_match_dense(pair):
    dense, sparse = pair
    x, u = 0.3 * _randn(2, 3, 101, seed=1), _randn(2, 3, 5, seed=2)
    form = sparse.descriptor
    Mrhs = dense.M @ (x @ dense.A.mT + dense.G(x) + u @ dense.B.mT).unsqueeze(-1)
    assert _rel(form.rhs(x, u), Mrhs.squeeze(-1)) < 1e-12
    assert _rel(sparse(x, u), dense(x, u)) < 1e-12
    for a, b in zip(sparse.jacobians(x, u), dense.jacobians(x, u), strict=True):
        assert a.shape == b.shape and _rel(a, b) < 1e-12
    J = form.rhs_jacobian(x).dense()
    assert _rel(J, dense.M @ dense.jacobians(x, u)[0]) < 1e-12


def test_cyclic_solve_and_transpose():
    T = CyclicTridiagonal(_randn(4, 3, 7, seed=3) + torch.tensor([0.0, 4.0, 0.0])[:, None])
    b = _randn(4, 7, 2, seed=4)
    torch.testing.assert_close(T.dense() @ T.solve(b), b, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(T.transpose().dense(), T.dense().mT, rtol=0, atol=0)
    singular = CyclicTridiagonal(torch.zeros(3, 5, dtype=F64))
    assert not torch.isfinite(singular.solve_vec(torch.ones(5, dtype=F64))).any()


def test_backward_euler_step_matches_dense(pair):
    dense, sparse = pair
    x = dense.x0 * torch.linspace(0.5, 2.0, 4, dtype=F64)[:, None]
    u = _randn(4, 5, seed=5)
    dd, ds = (ti.discretize(s, 0.01, "backward_euler") for s in pair)
    torch.testing.assert_close(ds.step(x, u), dd.step(x, u), rtol=0, atol=1e-10)
    for a, b in zip(ds.step_jacobians(x, u), dd.step_jacobians(x, u), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)
    X = ds.rollout(x, u[:, None].expand(4, 3, 5))
    lin = ds.banded_linearization(X, u[:, None].expand(4, 3, 5))
    A, B = ds.linearize(X, u[:, None].expand(4, 3, 5))
    v, w = _randn(4, 3, 101, seed=6), _randn(4, 3, 5, seed=7)
    torch.testing.assert_close(lin.apply_A(v), (A @ v[..., None])[..., 0], rtol=0, atol=1e-12)
    torch.testing.assert_close(lin.apply_B(w), (B @ w[..., None])[..., 0], rtol=0, atol=1e-12)
    torch.testing.assert_close(lin.apply_A_transpose(v), (A.mT @ v[..., None])[..., 0],
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_explicit_steps_match_dense(pair, method):
    x, u = 0.3 * _randn(3, 101, seed=8), _randn(3, 5, seed=9)
    dd, ds = (ti.discretize(s, 1e-5, method) for s in pair)
    assert _rel(ds.step(x, u), dd.step(x, u)) < 1e-12


def test_energy_conservation_of_convection():
    form = Burgers(1000, sparse=True).descriptor
    x = _randn(5, 1000, seed=10)
    N = form.stencil_form(x)
    # N(x, x)_i = -∫ z z_ξ φ_i: Σ_i N_i = -∫ z z_ξ = 0 and Σ_i x_i N_i = -∫ z² z_ξ = 0
    assert float(N.sum(-1).abs().max()) < 1e-12 * float(N.abs().max()) * 1000
    assert float((x * N).sum(-1).abs().max()) < 1e-12 * float(N.abs().max()) * 1000


def test_large_n_construction_is_linear_in_memory():
    n = 200_000
    sys = Burgers(n)
    assert sys.sparse and sys.descriptor_form() is sys.descriptor
    assert max(b.numel() for b in sys.buffers()) <= 5 * n
    assert sys.x0.shape == (n,) and sys.B.shape == (n, 5)
    assert max(b.numel() for b in sys.buffers()) <= 5 * n  # x0, B are O(n m)
    with pytest.raises(DenseLimitError, match="descriptor"):
        _ = sys.A
    with pytest.raises(DenseLimitError, match="DENSE_LIMIT"):
        _ = sys.G
    small = Burgers(50)
    assert not any(b.shape == (50, 50) for b in small.buffers())  # dense forms are lazy
    _ = small.A
    assert any(b.shape == (50, 50) for b in small.buffers())


def test_large_n_rollout_is_finite():
    sys = Burgers(20_000)
    dyn = ti.discretize(sys, 0.01, "backward_euler")
    X = dyn.rollout(sys.x0, torch.zeros(3, 5, dtype=F64))
    assert torch.isfinite(X).all()
    assert dyn.newton_iterations <= 3 * 6


def test_averaging_outputs():
    sys = Burgers(101, outputs=7, sparse=True)
    C = sys.C
    assert C.shape == (7, 101) and sys.output_dim == 7
    torch.testing.assert_close(C.sum(-1), torch.ones(7, dtype=F64), rtol=1e-14, atol=0)
    x = _randn(2, 101, seed=11)
    torch.testing.assert_close(sys.output(x), x @ C.mT, rtol=1e-13, atol=1e-14)
    # a constant state reads 1 everywhere; an FE function's average equals its exact mean
    torch.testing.assert_close(sys.output(torch.ones(101, dtype=F64)),
                               torch.ones(7, dtype=F64), rtol=1e-14, atol=0)
    torch.testing.assert_close(Burgers(101, outputs=7).output(x), sys.output(x),
                               rtol=1e-13, atol=1e-14)


def test_non_converging_newton_is_nan_for_that_member_only(pair):
    dyn = ti.discretize(pair[1], 0.01, "backward_euler", newton_max_iter=50)
    x = pair[0].x0.expand(3, 101).clone()
    x[1] *= 1e6  # this member's Newton matrix is far from the solution's: not in 50 steps
    dyn.newton_max_iter = 2
    y = dyn.step(x, torch.zeros(3, 5, dtype=F64))
    assert torch.isfinite(y[[0, 2]]).all() and torch.isnan(y[1]).all()


@pytest.mark.parametrize("kwargs, message", [
    (dict(sparse="yes"), "sparse must be None, True or False"),
    (dict(n=DENSE_LIMIT + 1, sparse=False), "sparse=False needs n <= DENSE_LIMIT"),
    (dict(outputs=0), "outputs must be an integer >= 1"),
    (dict(outputs=3, C=np.eye(101)), "either C or outputs"),
    (dict(C=np.eye(3), sparse=True), r"C must have shape .*101\), got \(3, 3\)"),
])
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Burgers(**kwargs)


def test_bad_input_tensors(pair):
    sys = pair[1]
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 101\)"):
        sys(torch.zeros(3, dtype=F64), torch.zeros(5, dtype=F64))
    with pytest.raises(ValueError, match="u is torch.float32"):
        sys(torch.zeros(101, dtype=F64), torch.zeros(5, dtype=torch.float32))
    with pytest.raises(ValueError, match="banded_linearization needs"):
        ti.discretize(pair[0], 0.01, "backward_euler").banded_linearization(
            torch.zeros(2, 101, dtype=F64), torch.zeros(1, 5, dtype=F64))


def test_closed_form_convection_equals_generic_stencil():
    form = Burgers(1000, sparse=True).descriptor
    assert form.convection_scale() == 1.0
    x = _randn(3, 1000, seed=12)
    N, Ng = form.stencil_form(x), form.generic_stencil_form(x)
    assert float((N - Ng).abs().max()) <= 1e-14 * float(Ng.abs().max())
    J, Jg = form.stencil_jacobian(x).diagonals, form.generic_stencil_jacobian(x).diagonals
    assert float((J - Jg).abs().max()) <= 1e-14 * float(Jg.abs().max())
    # a scaled Burgers stencil keeps the closed form; any other stencil takes the generic path
    from torch_ilqr.systems.descriptor import DescriptorQuadraticSystem
    args = (form.E_diagonals, form.A_diagonals)
    scaled = DescriptorQuadraticSystem(*args, 2.0 * form.stencil, form.F)
    assert scaled.convection_scale() == 2.0
    torch.testing.assert_close(scaled.stencil_form(x), 2.0 * Ng, rtol=1e-14, atol=1e-14)
    other = DescriptorQuadraticSystem(*args, form.stencil + 0.1 * torch.eye(3, dtype=F64), form.F)
    assert other.convection_scale() is None
    torch.testing.assert_close(other.stencil_form(x), other.generic_stencil_form(x),
                               rtol=0, atol=0)


def test_newton_increment_test_and_exact_guess(pair):
    dense, sparse = pair
    dyn = ti.discretize(sparse, 0.01, "backward_euler")
    x = dense.x0 * torch.linspace(0.5, 2.0, 16, dtype=F64)[:, None]
    u = _randn(16, 5, seed=13)
    y = dyn.step(x, u)
    # converged by the increment test: the residual r = E⁻¹R is at the tolerance's level
    form = sparse.descriptor
    R = form.mass_matrix.matvec(y - x) - 0.01 * form.rhs(y, u)
    assert float(form.apply_mass_inverse(R).abs().max()) < 1e-11
    # batched members equal the same members stepped one at a time
    for b in (0, 7, 15):
        torch.testing.assert_close(dyn.step(x[b], u[b]), y[b], rtol=0, atol=1e-13)
    # the exact solution as guess passes the certified residual test with no solve
    its = dyn.newton_iterations
    torch.testing.assert_close(dyn.step(x, u, guess=y), y, rtol=0, atol=0)
    assert dyn.newton_iterations == its


def test_descriptor_rollout_with_extrapolated_guesses_matches_steps(pair):
    dyn = ti.discretize(pair[1], 0.01, "backward_euler")
    x0 = pair[0].x0 * torch.tensor([1.0, 1.5], dtype=F64)[:, None]
    U = 0.1 * torch.sin(0.01 * torch.arange(30, dtype=F64)[:, None]
                        * torch.arange(1, 6, dtype=F64)).expand(2, 30, 5)
    X = dyn.rollout(x0, U)
    xs = [x0]
    for k in range(30):
        xs.append(dyn.step(xs[-1], U[:, k]))
    torch.testing.assert_close(X, torch.stack(xs, dim=-2), rtol=0, atol=1e-11)
    Xd = ti.discretize(pair[0], 0.01, "backward_euler").rollout(x0, U)
    torch.testing.assert_close(X, Xd, rtol=0, atol=1e-10)


def test_non_finite_member_is_nan_alone(pair):
    dyn = ti.discretize(pair[1], 0.01, "backward_euler")
    x = pair[0].x0.expand(4, 101).clone()
    x[2, 5] = float("nan")
    y = dyn.step(x, torch.zeros(4, 5, dtype=F64))
    assert torch.isnan(y[2]).all() and torch.isfinite(y[[0, 1, 3]]).all()
    torch.testing.assert_close(y[0], y[3], rtol=0, atol=0)


def test_newton_kernels_agree(pair):
    """The constant-diagonal, the per-entry-diagonal and the generic-stencil evaluations of
    the backward-Euler residual and Newton matrices agree, and so do their steps."""
    form = pair[1].descriptor
    x, c0 = 0.3 * _randn(3, 101, seed=14), _randn(3, 101, seed=15)
    newton = form.backward_euler_newton(0.01, 3)
    assert newton._scalar is not None and newton.lam == 1.0
    out = []
    for scalar, lam in ((newton._scalar, 1.0), (None, 1.0), (None, None)):
        newton._scalar, newton.lam = scalar, lam
        newton._pad[0][:, 1:-1] = x
        newton._evaluate(0, c0)
        out.append((newton._R[0].clone(), newton._S[0].clone()))
    form._newton = None
    for R, S in out[1:]:
        torch.testing.assert_close(R, out[0][0], rtol=0, atol=1e-15)
        torch.testing.assert_close(S, out[0][1], rtol=0, atol=1e-15)
    from torch_ilqr.systems.descriptor import DescriptorQuadraticSystem
    generic = DescriptorQuadraticSystem(form.E_diagonals, form.A_diagonals,
                                        form.stencil + 0.0 * torch.eye(3, dtype=F64), form.F)
    generic.convection_scale = lambda: None  # force the generic stencil path
    y0 = pair[0].x0.expand(2, 101)
    u = _randn(2, 5, seed=16)
    a = ti.discretize(pair[1], 0.01, "backward_euler").step(y0, u)
    b = ti.discretize(generic, 0.01, "backward_euler").step(y0, u)
    torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
