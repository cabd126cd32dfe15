"""QuadraticSystem: forward, Jacobians, batching, projection and argument checks (float64)."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from torch_ilqr.systems.base import autograd_jacobians
from torch_ilqr.systems.quadratic import (
    DenseQuadraticTerm,
    QuadraticSystem,
    ReducedQuadraticSystem,
    SparseQuadraticTerm,
    as_quadratic_term,
)

N, M, P, R = 5, 2, 3, 3
F64 = torch.float64


def _randn(*shape, seed=0):
    return torch.randn(*shape, dtype=F64, generator=torch.Generator().manual_seed(seed))


@pytest.fixture
def mats():
    return dict(A=_randn(N, N, seed=1), G=_randn(N, N * N, seed=2), B=_randn(N, M, seed=3),
                C=_randn(P, N, seed=4))


@pytest.fixture
def system(mats):
    return QuadraticSystem(**mats)


@pytest.fixture
def projection():
    """Biorthogonal V, W (n, r) with W^T V = I, as NumPy arrays (the reduction's format)."""
    V = _randn(N, R, seed=5)
    W0 = _randn(N, R, seed=6)
    W = W0 @ torch.linalg.inv(V.mT @ W0)
    return SimpleNamespace(V=V.numpy(), W=W.numpy())


def kron_rhs(mats, x, u):
    """A x + G (x ⊗ x) + B u for one x (n,), with the explicit Kronecker product."""
    return mats["A"] @ x + mats["G"] @ torch.kron(x, x) + mats["B"] @ u


@pytest.mark.parametrize("form", ["matrix", "tensor", "term"])
def test_forward_matches_kronecker_formula(mats, form):
    G = mats["G"]
    G = {"matrix": G, "tensor": G.reshape(N, N, N),
         "term": DenseQuadraticTerm(G.reshape(N, N, N))}[form]
    sys = QuadraticSystem(mats["A"], G, mats["B"], mats["C"])
    x, u = _randn(N, seed=7), _randn(M, seed=8)
    torch.testing.assert_close(sys(x, u), kron_rhs(mats, x, u), rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(sys.output(x), mats["C"] @ x, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(sys.G.kron_matrix(), mats["G"], rtol=0, atol=0)


def test_jacobians_match_autograd_and_finite_differences(system, mats):
    x, u = _randn(4, N, seed=9), _randn(4, M, seed=10)
    fx, fu = system.jacobians(x, u)
    ax, au = autograd_jacobians(system, x, u)
    torch.testing.assert_close(fx, ax, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(fu, au, rtol=1e-12, atol=1e-12)
    # central differences are exact for a quadratic up to round-off
    d = 1e-4
    eye = torch.eye(N, dtype=F64)
    fd = torch.stack([(system(x + d * e, u) - system(x - d * e, u)) / (2 * d) for e in eye], -1)
    assert float((fd - fx).norm() / fx.norm()) < 1e-8
    # the thesis's formula f_x = A + G (x ⊗ I + I ⊗ x), one sample
    x0 = x[0]
    I = torch.eye(N, dtype=F64)
    ref = mats["A"] + mats["G"] @ (torch.kron(x0[:, None], I) + torch.kron(I, x0[:, None]))
    torch.testing.assert_close(fx[0], ref, rtol=1e-12, atol=1e-12)
    assert system.analytic_jacobians


def test_batched_over_leading_dims_equals_loop(system):
    x, u = _randn(2, 3, N, seed=11), _randn(2, 3, M, seed=12)
    f = system(x, u)
    fx, fu = system.jacobians(x, u)
    assert f.shape == (2, 3, N) and fx.shape == (2, 3, N, N) and fu.shape == (2, 3, N, M)
    for i in range(2):
        for j in range(3):
            fij = system(x[i, j], u[i, j])
            fxij, fuij = system.jacobians(x[i, j], u[i, j])
            assert fxij.shape == (N, N) and fuij.shape == (N, M)
            torch.testing.assert_close(f[i, j], fij, rtol=1e-14, atol=1e-14)
            torch.testing.assert_close(fx[i, j], fxij, rtol=1e-14, atol=1e-14)
            torch.testing.assert_close(fu[i, j], fuij, rtol=0, atol=0)


def test_leading_dims_broadcast_between_x_and_u(system):
    x, u = _randn(4, 1, N, seed=13), _randn(3, M, seed=14)
    f = system(x, u)
    fx, fu = system.jacobians(x, u)
    assert f.shape == (4, 3, N) and fx.shape == (4, 3, N, N) and fu.shape == (4, 3, N, M)
    torch.testing.assert_close(f[2, 1], system(x[2, 0], u[1]), rtol=1e-14, atol=1e-14)


def test_projection_matches_dense_kronecker_formula(system, mats, projection):
    rom = system.project(projection)
    V, W = torch.from_numpy(projection.V), torch.from_numpy(projection.W)
    assert isinstance(rom, ReducedQuadraticSystem)
    assert (rom.state_dim, rom.control_dim, rom.output_dim) == (R, M, P)
    torch.testing.assert_close(rom.G.kron_matrix(), W.mT @ mats["G"] @ torch.kron(V, V),
                               rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rom.A, W.mT @ mats["A"] @ V, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rom.B, W.mT @ mats["B"], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rom.C, mats["C"] @ V, rtol=1e-12, atol=1e-12)


def test_reduced_dynamics_is_petrov_galerkin(system, projection):
    """f_r(x_r, u) = W^T f(V x_r, u) and y_r = C V x_r, batched."""
    rom = system.project(projection)
    xr, u = _randn(2, 4, R, seed=15), _randn(2, 4, M, seed=16)
    torch.testing.assert_close(rom(xr, u), rom.restrict(system(rom.lift(xr), u)),
                               rtol=1e-11, atol=1e-11)
    torch.testing.assert_close(rom.output(xr), system.output(rom.lift(xr)), rtol=1e-12,
                               atol=1e-12)
    fxr, _ = rom.jacobians(xr, u)
    fx, _ = system.jacobians(rom.lift(xr), u)
    torch.testing.assert_close(fxr, rom.W.mT @ fx @ rom.V, rtol=1e-11, atol=1e-11)


def test_lift_and_restrict(system, projection):
    rom = system.project(projection)
    xr = _randn(3, 2, R, seed=17)
    x = rom.lift(xr)
    assert x.shape == (3, 2, N)
    torch.testing.assert_close(x, xr @ rom.V.mT, rtol=0, atol=0)
    torch.testing.assert_close(rom.restrict(x), xr, rtol=1e-12, atol=1e-12)
    x_full = _randn(N, seed=18)
    torch.testing.assert_close(rom.restrict(x_full), rom.W.mT @ x_full, rtol=1e-14, atol=1e-14)


def test_identity_projection_reproduces_system(system):
    eye = np.eye(N)
    rom = system.project(SimpleNamespace(V=eye, W=eye))
    for name in ("A", "B", "C"):
        torch.testing.assert_close(getattr(rom, name), getattr(system, name), rtol=0, atol=1e-15)
    torch.testing.assert_close(rom.G.dense(), system.G.dense(), rtol=0, atol=1e-14)
    x, u = _randn(6, N, seed=19), _randn(6, M, seed=20)
    torch.testing.assert_close(rom(x, u), system(x, u), rtol=1e-13, atol=1e-13)


def test_to_float32_and_dtype_mismatch(system):
    x, u = _randn(3, N, seed=21), _randn(3, M, seed=22)
    ref = system(x, u)
    sys32 = QuadraticSystem(system.A, system.G.dense(), system.B, system.C).to(torch.float32)
    assert sys32.A.dtype == sys32.G.G3.dtype == sys32.C.dtype == torch.float32
    out = sys32(x.float(), u.float())
    assert out.dtype == torch.float32
    torch.testing.assert_close(out.double(), ref, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"x is torch.float32 .* system is torch.float64"):
        system(x.float(), u)


def test_default_output_is_identity(mats):
    sys = QuadraticSystem(mats["A"], mats["G"], mats["B"])
    x = _randn(2, N, seed=23)
    assert sys.output_dim == N
    torch.testing.assert_close(sys.output(x), x, rtol=0, atol=0)


def _zeros(*shape):
    return torch.zeros(shape, dtype=F64)


# check_shape shows a free size as '*'
BAD_ARGUMENTS = {
    "A_not_square": (dict(A=_zeros(N, N + 1)), r"A must be a square .* got shape \(5, 6\)"),
    "A_nonfinite": (dict(A=torch.full((N, N), float("nan"), dtype=F64)), r"A must be finite"),
    "B_rows": (dict(B=_zeros(N + 1, M)), r"B must have shape \(5, '\*'\), got \(6, 2\)"),
    "B_vector": (dict(B=_zeros(N)), r"B must have shape \(5, '\*'\), got \(5,\)"),
    "C_cols": (dict(C=_zeros(P, N - 1)), r"C must have shape \('\*', 5\), got \(3, 4\)"),
    "G_matrix_cols": (dict(G=_zeros(N, N * N - 1)), r"G must have shape \(5, 25\), got \(5, 24\)"),
    "G_tensor": (dict(G=_zeros(N, N, N + 1)), r"G must have shape \(5, 5, 5\), got \(5, 5, 6\)"),
    "G_term_dim": (dict(G=DenseQuadraticTerm(_zeros(4, 4, 4))),
                   r"G must act on 5 states, got a term with state_dim=4"),
    "G_inf": (dict(G=torch.full((N, N * N), float("inf"), dtype=F64)), r"G must be finite"),
    "B_not_numeric": (dict(B="abc"), r"B must be array-like"),
}


@pytest.mark.parametrize("case", list(BAD_ARGUMENTS))
def test_bad_constructor_arguments(mats, case):
    changes, message = BAD_ARGUMENTS[case]
    with pytest.raises(ValueError, match=message):
        QuadraticSystem(**{**mats, **changes})


BAD_PROJECTIONS = {
    "missing_W": (SimpleNamespace(V=np.eye(N)[:, :R]), r"W is missing"),
    "V_rows": (SimpleNamespace(V=np.eye(N + 1)[:, :R], W=np.eye(N)[:, :R]),
               r"V must have shape \(5, '\*'\), got \(6, 3\)"),
    "shapes_differ": (SimpleNamespace(V=np.eye(N)[:, :R], W=np.eye(N)[:, :R - 1]),
                      r"V and W must have equal shapes"),
    "not_biorthogonal": (SimpleNamespace(V=np.eye(N)[:, :R], W=2 * np.eye(N)[:, :R]),
                         r"W\^T V must be I, but max\|W\^T V - I\| = 1"),
    "nonfinite": (SimpleNamespace(V=np.full((N, R), np.nan), W=np.eye(N)[:, :R]),
                  r"V must be finite"),
}


@pytest.mark.parametrize("case", list(BAD_PROJECTIONS))
def test_bad_projection(system, case):
    proj, message = BAD_PROJECTIONS[case]
    with pytest.raises(ValueError, match=message):
        system.project(proj)


@pytest.mark.parametrize(
    "x, u, message",
    [((N + 1,), (M,), r"x must have shape \(\.\.\., 5\), got \(6,\)"),
     ((2, N), (2, M + 1), r"u must have shape \(\.\.\., 2\), got \(2, 3\)")],
)
def test_bad_call_shapes(system, x, u, message):
    with pytest.raises(ValueError, match=message):
        system(torch.zeros(x, dtype=F64), torch.zeros(u, dtype=F64))
    with pytest.raises(ValueError, match=message):
        system.jacobians(torch.zeros(x, dtype=F64), torch.zeros(u, dtype=F64))


def _sparse_G3(n: int, nnz: int, seed: int = 11) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    G3 = torch.zeros(n, n, n, dtype=F64)
    flat = torch.randperm(n**3, generator=g)[:nnz]
    G3.view(-1)[flat] = torch.randn(nnz, dtype=F64, generator=g)
    return G3


def test_sparse_term_equals_dense_term():
    n, r = 20, 4
    G3 = _sparse_G3(n, 150)
    dense, sparse = DenseQuadraticTerm(G3), SparseQuadraticTerm.from_dense(G3)
    assert sparse.values.numel() == 150
    x = _randn(3, 2, n, seed=12)  # two leading dims
    torch.testing.assert_close(sparse(x), dense(x), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(sparse.jacobian(x), dense.jacobian(x), rtol=1e-12, atol=1e-12)
    V, W = _randn(n, r, seed=13), _randn(n, r, seed=14)
    torch.testing.assert_close(sparse.project(V, W), dense.project(V, W), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(sparse.dense(), G3, rtol=0, atol=0)


def test_sparse_storage_is_chosen_by_density():
    n = 20
    assert isinstance(as_quadratic_term(_sparse_G3(n, 400), n), SparseQuadraticTerm)  # 5 %
    assert isinstance(as_quadratic_term(_sparse_G3(n, 401), n), DenseQuadraticTerm)
    small = _sparse_G3(5, 3)  # n < 16: dense however sparse
    assert isinstance(as_quadratic_term(small, 5), DenseQuadraticTerm)
    sys_ = QuadraticSystem(torch.eye(n, dtype=F64), _sparse_G3(n, 40), torch.ones(n, 1, dtype=F64))
    x, u = _randn(4, n, seed=15), _randn(4, 1, seed=16)
    fx, _ = sys_.jacobians(x, u)
    fx_ref, _ = autograd_jacobians(sys_, x, u)
    torch.testing.assert_close(fx, fx_ref, rtol=1e-12, atol=1e-12)


def test_sparse_term_bad_shapes():
    with pytest.raises(ValueError, match="indices must be"):
        SparseQuadraticTerm(torch.zeros(2, 4, dtype=torch.long), torch.zeros(4), 3)
