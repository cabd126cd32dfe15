"""The backward-Euler Newton solver's fast paths: F u over column ranges, the predictor formed
in the solver's buffer, the converged step written straight to ``out``."""

import torch

import torch_ilqr as ti
from torch_ilqr.systems.backward_euler import _column_ranges
from torch_ilqr.systems.burgers import Burgers


def _newton(n, inputs="galerkin", batch=3):
    sys_ = Burgers(n, 5, 5e-3, z0="sin", input_matrix=inputs, sparse=True)
    form = ti.discretize(sys_, 0.01, "backward_euler")._descriptor()
    return sys_, form, form.backward_euler_newton(0.01, batch)


def test_constant_equals_dense_product():
    g = torch.Generator().manual_seed(0)
    for n in (3, 7, 101, 1000):
        for inputs in ("galerkin", "point_sampled"):
            _, form, newton = _newton(n, inputs)
            assert n < 100 or newton._F_ranges is not None  # tiny n: the dense product
            x = torch.randn(3, n, generator=g, dtype=torch.float64)
            u = torch.randn(3, 5, generator=g, dtype=torch.float64)
            ref = form.mass_matrix.matvec(x) + 0.01 * u @ form.F.mT
            torch.testing.assert_close(newton._constant(x, u), ref, rtol=0, atol=1e-15)


def test_column_ranges_fall_back_for_dense_F():
    F = torch.ones(10, 5, dtype=torch.float64)
    assert _column_ranges(F) is None
    F = torch.zeros(10, 3, dtype=torch.float64)
    F[2:4, 0], F[5, 2] = 1.0, 2.0
    ranges = _column_ranges(F)
    assert [(j, a, b) for j, a, b, _ in ranges] == [(0, 2, 4), (2, 5, 6)]


def test_previous_predictor_and_out_match_plain_solve():
    sys_, form, newton = _newton(201)
    g = torch.Generator().manual_seed(1)
    x = sys_.x0.expand(3, -1).clone()
    x_prev = x + 1e-3 * torch.randn(3, 201, generator=g, dtype=torch.float64)
    u = 0.1 * torch.randn(3, 5, generator=g, dtype=torch.float64)
    y_ref, its_ref = newton.solve(x, u, 2 * x - x_prev, 1e-12, 50)
    out = torch.empty(3, 201, dtype=torch.float64)
    y, its = newton.solve(x, u, None, 1e-12, 50, out=out, previous=(x_prev,))
    assert y.data_ptr() == out.data_ptr() and its == its_ref
    torch.testing.assert_close(out, y_ref, rtol=0, atol=1e-14)
    x_prev2 = x + 3e-3 * torch.randn(3, 201, generator=g, dtype=torch.float64)
    y_ref, its_ref = newton.solve(x, u, 3 * x - 3 * x_prev + x_prev2, 1e-12, 50)
    y, its = newton.solve(x, u, None, 1e-12, 50, out=out, previous=(x_prev, x_prev2))
    assert its == its_ref
    torch.testing.assert_close(out, y_ref, rtol=0, atol=1e-14)


def test_rollout_matches_stepping():
    sys_, _, _ = _newton(101)
    dyn = ti.discretize(sys_, 0.01, "backward_euler")
    U = 0.1 * torch.randn(2, 20, 5, generator=torch.Generator().manual_seed(2),
                          dtype=torch.float64)
    X = dyn.rollout(sys_.x0.expand(2, -1), U)
    hist = [sys_.x0.expand(2, -1)]
    for k in range(20):
        x = hist[-1]
        guess = (None if k == 0 else 2 * x - hist[-2] if k == 1
                 else 3 * x - 3 * hist[-2] + hist[-3] if k == 2
                 else 4 * x - 6 * hist[-2] + 4 * hist[-3] - hist[-4])
        y = dyn.step(x, U[:, k], guess)
        torch.testing.assert_close(X[:, k + 1], y, rtol=0, atol=1e-13)
        hist.append(y)


def test_non_converging_member_is_nan_alone():
    sys_, form, newton = _newton(101, batch=2)
    x = sys_.x0.expand(2, -1).clone()
    x[1] *= 1e6  # far outside Newton's reach in ten iterations
    u = torch.zeros(2, 5, dtype=torch.float64)
    out = torch.empty(2, 101, dtype=torch.float64)
    y, _ = newton.solve(x, u, None, 1e-12, 10, out=out, previous=(x,))
    assert bool(torch.isfinite(y[0]).all()) and bool(torch.isnan(y[1]).all())
    ref, _ = form.backward_euler_newton(0.01, 1).solve(x[:1], u[:1], None, 1e-12, 50)
    torch.testing.assert_close(y[0], ref[0], rtol=0, atol=1e-10)
