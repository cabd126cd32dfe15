"""The sequential solver's compiled backward pass (``compiled_lq.riccati_backward``, chosen by
``ILQR(backward=...)``) against the torch sweep, and the sparse step Jacobians it uses
(``ColumnPattern``, ``QuadraticSystem.sparse_jacobians``, ``sparse_linearize``)."""

import math

import pytest
import torch

import torch_ilqr as ti
from tests.beyond_helpers import one_thread  # noqa: F401 (autouse)
from tests.conftest import pendulum_problem
from torch_ilqr._internal.sparse import ColumnPattern
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.riccati import Jacobians, _backward, backward_pass

pytestmark = pytest.mark.skipif(not compiled_lq.available(), reason="numba is not installed")
F64 = torch.float64


def _problem(Bn, N, n, m, per_member, seed=0, density=1.0):
    """Random Jacobians (A with about ``density`` of its entries nonzero, the same pattern
    for every step), a trajectory and a QuadraticCost with a per-member target."""
    g = torch.Generator().manual_seed(seed)

    def rnd(*shape):
        return torch.randn(*shape, generator=g, dtype=F64)

    A = rnd(Bn, N, n, n) / math.sqrt(n)
    A = A * (torch.rand(n, n, generator=g) < density)
    Lq, Lr = rnd(n, n), rnd(m, m)
    Q = Lq @ Lq.T / n + 0.1 * torch.eye(n, dtype=F64)
    R = Lr @ Lr.T / m + torch.eye(m, dtype=F64)
    Qf = 2.0 * Q
    if per_member:
        scale = (1 + torch.arange(Bn, dtype=F64))[:, None, None]
        Q, R = Q * scale, R * scale
    cost = ti.QuadraticCost(Q, R, Qf, target=rnd(Bn, n))
    return A, rnd(Bn, N, n, m), rnd(Bn, N + 1, n), rnd(Bn, N, m), cost


def _assert_same(got, want):
    for f in ("G", "d1", "d2"):
        w = getattr(want, f)
        torch.testing.assert_close(getattr(got, f), w, rtol=1e-10,
                                   atol=1e-12 * float(w.abs().max()))
    assert torch.equal(got.ok, want.ok) and torch.equal(got.finite, want.finite)


@pytest.mark.parametrize("shift", [False, True])
@pytest.mark.parametrize("per_member", [False, True])
@pytest.mark.parametrize("Bn,N,n,m", [(1, 1, 1, 1), (3, 40, 4, 2), (2, 100, 2, 1),
                                      (2, 17, 11, 3), (2, 9, 16, 5)])
def test_compiled_backward_equals_the_torch_sweep(Bn, N, n, m, per_member, shift):
    """Loops (n < 12) and BLAS products (n >= 12), with and without the LM shift (the value
    of the shifted gains, Tassa et al. 2012 eq. 11), shared and per-member weights: G, d1,
    d2 to 1e-10."""
    A, Bu, X, U, cost = _problem(Bn, N, n, m, per_member, seed=N + n)
    mu = 0.3 * (1 + torch.arange(Bn, dtype=F64)) if shift else None
    want = _backward(Jacobians(A, Bu), X, U, cost, mu, method="torch")
    got = _backward(Jacobians(A, Bu), X, U, cost, mu, method="compiled")
    _assert_same(got, want)
    assert got.ok.all()


@pytest.mark.parametrize("n,m", [(8, 2), (12, 1), (20, 3), (40, 2)])
def test_sparse_jacobians_give_the_dense_sweep(n, m):
    """A with ~10 % nonzeros: the CSC products give the dense result (1e-10), from a pattern
    handed over (``Jacobians(None, Bu, sparse)``) and, from n = SPARSE_MIN_N, from one found
    in A's values."""
    A, Bu, X, U, cost = _problem(2, 30, n, m, True, seed=n, density=0.1)
    pattern = ColumnPattern(A.ne(0).flatten(0, 1).any(0))
    found = compiled_lq.column_pattern(A)
    if n < compiled_lq.SPARSE_MIN_N:
        assert found is None
    else:
        assert torch.equal(found.rows, pattern.rows) and torch.equal(found.ptr, pattern.ptr)
    assert pattern.nnz <= 0.2 * n * n + 3 * n
    want = _backward(Jacobians(A, Bu), X, U, cost, None, method="torch")
    _assert_same(_backward(Jacobians(A, Bu), X, U, cost, None, method="compiled"), want)
    sparse = Jacobians(None, Bu, (pattern, pattern.gather(A)))
    _assert_same(_backward(sparse, X, U, cost, None, method="compiled"), want)
    mu = torch.tensor([0.0, 2.0], dtype=F64)
    _assert_same(_backward(sparse, X, U, cost, mu, method="compiled"),
                 _backward(Jacobians(A, Bu), X, U, cost, mu, method="torch"))
    assert torch.equal(sparse.A, A)  # formed from the pattern on demand
    assert torch.equal(sparse.select(torch.tensor([1])).A, A[1:])


def test_column_pattern_declines_dense_or_small_jacobians():
    A, *_ = _problem(1, 3, 40, 1, False, density=0.5)
    assert compiled_lq.column_pattern(A) is None  # 50 % nonzeros
    A, *_ = _problem(1, 3, 20, 1, False, density=0.05)
    assert compiled_lq.column_pattern(A) is None  # n < SPARSE_MIN_N: dense products as fast


def test_column_pattern_order_and_diagonal():
    mask = torch.tensor([[0, 1, 0], [0, 0, 0], [1, 0, 0]], dtype=torch.bool)
    p = ColumnPattern(mask)
    assert p.ptr.tolist() == [0, 2, 4, 5]  # column 0: rows 0 (diagonal), 2; 1: rows 0, 1; 2: 2
    assert p.rows.tolist() == [0, 2, 0, 1, 2] and p.cols.tolist() == [0, 0, 1, 1, 2]
    assert p.diagonal.tolist() == [0, 3, 4]
    M = torch.arange(9, dtype=F64).reshape(3, 3) * (mask | torch.eye(3, dtype=torch.bool))
    torch.testing.assert_close(p.dense(p.gather(M)), M, rtol=0, atol=0)
    with pytest.raises(ValueError, match="outside the sparsity pattern"):
        p.positions(torch.tensor([1]), torch.tensor([0]))
    with pytest.raises(ValueError, match="mask must be a square"):
        ColumnPattern(torch.ones(2, 3, dtype=torch.bool))


def test_compiled_backward_reports_a_not_positive_definite_member():
    """(A QuadraticCost's R is positive definite, so the kernel is called directly.)"""
    A, Bu, X, U, cost = _problem(3, 10, 2, 1, False)
    q, r, qN = cost.gradients(X, U)
    R = torch.stack([cost.R, -5.0 * torch.ones(1, 1, dtype=F64), cost.R])
    G, d1, d2, pd, finite = compiled_lq.riccati_backward(A, Bu, cost.Q, R, cost.Qf, q, r, qN)
    assert pd.tolist() == [True, False, True] and finite.all()
    assert float(G[1].abs().max()) == 0.0
    good = _backward(Jacobians(A, Bu), X, U, cost, None, method="torch")
    torch.testing.assert_close(G[[0, 2]], good.G[[0, 2]], rtol=1e-10, atol=1e-12)
    R[1] = float("nan")
    G, d1, d2, pd, finite = compiled_lq.riccati_backward(A, Bu, cost.Q, R, cost.Qf, q, r, qN)
    assert pd.tolist() == [True, False, True] and finite.tolist() == [True, False, True]
    assert torch.isnan(G[1]).all()


def test_backward_method_choice_and_errors():
    A, Bu, X, U, cost = _problem(2, 5, 3, 1, False)
    dyn, pcost, x0, U0 = pendulum_problem(N=10)
    with pytest.raises(ValueError, match="backward must be one of"):
        ti.ILQR(dyn, pcost, backward="riccati")
    with pytest.raises(ValueError, match="does not support control bounds"):
        ti.ILQR(dyn, pcost, backward="compiled", u_lower=-1.0, u_upper=1.0).solve(x0, U0)
    auto = ti.AutodiffCost(lambda x, u: (x * x).sum(-1) + (u * u).sum(-1),
                           lambda x: (x * x).sum(-1), state_dim=2, control_dim=1)
    with pytest.raises(ValueError, match="does not support an AutodiffCost"):
        ti.ILQR(dyn, auto, backward="compiled").solve(x0, U0)
    Xg = X.clone().requires_grad_(True)
    with pytest.raises(ValueError, match="do not require grad"):
        backward_pass(A, Bu, Xg, U, cost, method="compiled")
    G = backward_pass(A, Bu, Xg, U, cost).G  # "auto": the torch sweep, gradients flow
    assert G.requires_grad
    torch.testing.assert_close(G.detach(), backward_pass(A, Bu, X, U, cost, method="compiled").G,
                               rtol=1e-10, atol=1e-12)


def _fd_burgers(n: int, dt: float = 0.01):
    """Periodic central-difference Burgers, xdot = ν D2 x − ½ D1(x²) + B u, sparse G (2n
    nonzeros): explicit Euler dynamics and a quadratic cost."""
    h, i = 1.0 / n, torch.arange(n)
    eye = torch.eye(n, dtype=F64)
    up = torch.roll(eye, 1, dims=1)
    A = 4e-3 * (up + up.T - 2.0 * eye) / h**2
    G = torch.zeros(n, n, n, dtype=F64)
    G[i, (i + 1) % n, (i + 1) % n] = -1.0 / (4.0 * h)
    G[i, (i - 1) % n, (i - 1) % n] = 1.0 / (4.0 * h)
    B = torch.zeros(n, 3, dtype=F64)
    B[i, (i * 3) // n] = 1.0
    system = ti.systems.QuadraticSystem(A, G, B)
    cost = ti.QuadraticCost(0.5 * eye, 500.0 * torch.eye(3, dtype=F64), 0.5 * eye)
    return system, ti.discretize(system, dt, "euler"), cost, 0.5 * torch.sin(2 * math.pi * i * h)


def test_quadratic_system_sparse_jacobians_equal_the_dense_ones():
    system, dyn, _, x0 = _fd_burgers(24)
    assert isinstance(system.G, ti.systems.quadratic.SparseQuadraticTerm)
    x = x0 + 0.1 * torch.randn(5, 7, 24, dtype=F64, generator=torch.Generator().manual_seed(0))
    u = torch.randn(5, 7, 3, dtype=F64)
    pattern, fx, fu = system.sparse_jacobians(x, u)
    assert pattern.nnz == 3 * 24  # the periodic tridiagonal stencil
    want_fx, want_fu = system.jacobians(x, u)
    torch.testing.assert_close(pattern.dense(fx), want_fx, rtol=1e-14, atol=1e-12)
    torch.testing.assert_close(fu, want_fu, rtol=0, atol=0)
    X, U = torch.cat([x, x[:, -1:]], dim=1), u
    pattern, values, Bu = dyn.sparse_linearize(X, U)
    A, Bd = dyn.linearize(X, U)
    torch.testing.assert_close(pattern.dense(values), A, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(Bu, Bd, rtol=0, atol=0)
    with torch.no_grad():  # the pattern follows the buffers
        system.A[0, 12] = 1.0
    pattern, fx, _ = system.sparse_jacobians(x, u)
    torch.testing.assert_close(pattern.dense(fx), system.jacobians(x, u)[0], rtol=1e-14,
                               atol=1e-12)
    assert ti.discretize(system, 0.01, "rk4").sparse_linearize(X, U) is None
    small = ti.systems.QuadraticSystem(torch.eye(3, dtype=F64), torch.ones(3, 3, 3, dtype=F64),
                                       torch.ones(3, 1, dtype=F64))
    assert small.sparse_jacobians(x[..., :3], u[..., :1]) is None  # a dense quadratic term


@pytest.mark.parametrize("line_search,regularization", [(True, 0.0), (False, 0.0),
                                                         (True, 1e-3)])
def test_whole_solves_agree_with_either_backward_pass(line_search, regularization):
    """The pendulum (batch 3, dense loops) and the sparse FD Burgers FOM (n = 30, CSC
    products): same iterations and statuses, costs to 1e-10."""
    dyn, cost, x0, U0 = pendulum_problem(N=60)
    x0 = x0 + 0.05 * torch.randn(3, 2, dtype=F64, generator=torch.Generator().manual_seed(1))
    _, fom, fcost, z0 = _fd_burgers(30)
    for d, c, start, U in ((dyn, cost, x0, U0), (fom, fcost, z0, torch.zeros(80, 3, dtype=F64))):
        res = {b: ti.ILQR(d, c, tol=1e-10, max_iter=200, line_search=line_search,
                          regularization=regularization, backward=b,
                              time_parallel=False).solve(start, U)
               for b in ("torch", "auto")}
        assert torch.equal(res["auto"].iterations, res["torch"].iterations)
        assert res["auto"].statuses() == res["torch"].statuses()
        torch.testing.assert_close(res["auto"].cost, res["torch"].cost, rtol=1e-10, atol=0)
        torch.testing.assert_close(res["auto"].U, res["torch"].U, rtol=1e-7, atol=1e-9)


def test_the_solver_hands_sparse_jacobians_to_the_compiled_sweep(monkeypatch):
    _, fom, cost, z0 = _fd_burgers(30)
    seen = []
    real = compiled_lq.riccati_backward

    def spy(A, *args, pattern=None, **kw):
        seen.append((tuple(A.shape), pattern))
        return real(A, *args, pattern=pattern, **kw)

    monkeypatch.setattr(compiled_lq, "riccati_backward", spy)
    ti.ILQR(fom, cost, max_iter=2).solve(z0, torch.zeros(20, 3, dtype=F64))
    assert seen and all(p is not None and shape == (1, 20, 90) for shape, p in seen)
