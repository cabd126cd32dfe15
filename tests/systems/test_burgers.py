"""Burgers FE model: matrices, conservation, structured quadratic term, Cole-Hopf convergence."""

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg
import torch
from scipy.integrate import solve_ivp
from scipy.special import ive

from torch_ilqr.systems.base import autograd_jacobians
from torch_ilqr.systems.burgers import Burgers
from torch_ilqr.systems.quadratic import PeriodicStencilTerm

F64 = torch.float64


def _randn(*shape, seed=0):
    return torch.randn(*shape, dtype=F64, generator=torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module")
def small():
    return Burgers(9, 3, 0.01)


def test_shapes_and_matrices():
    n, m, eps = 12, 4, 0.02
    sys = Burgers(n, m, eps)
    assert (sys.state_dim, sys.control_dim, sys.output_dim) == (n, m, n)
    assert sys.M.shape == sys.K.shape == sys.A.shape == sys.C.shape == (n, n)
    assert sys.B.shape == (n, m) and sys.x0.shape == sys.nodes.shape == (n,)
    assert all(b.dtype == F64 for b in sys.buffers())
    h = 1 / n
    torch.testing.assert_close(sys.nodes, torch.arange(n, dtype=F64) * h, rtol=1e-15, atol=1e-16)
    i = torch.arange(n)
    M, K = torch.zeros(n, n, dtype=F64), torch.zeros(n, n, dtype=F64)
    M[i, i], M[i, (i + 1) % n], M[i, (i - 1) % n] = 4 * h / 6, h / 6, h / 6
    K[i, i], K[i, (i + 1) % n], K[i, (i - 1) % n] = 2 / h, -1 / h, -1 / h
    torch.testing.assert_close(sys.M, M, rtol=1e-15, atol=0)
    torch.testing.assert_close(sys.K, K, rtol=1e-15, atol=0)
    torch.testing.assert_close(sys.M @ sys.A, -eps * K, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(sys.C, torch.eye(n, dtype=F64), rtol=0, atol=0)


def test_stencil_matches_quadrature_assembly():
    """The QQR trilinear form N3[i, j, k] = -∫ φ_i φ_j φ_k', assembled by Gauss quadrature."""
    n = 7
    h = 1 / n
    r, w = np.polynomial.legendre.leggauss(3)  # exact for the cubic integrand
    phi = np.stack([(1 - r) / 2, (1 + r) / 2], 1)
    dphi = np.array([-1 / h, 1 / h])
    ref = np.zeros((n, n, n))
    for e in range(n):
        nodes = [e, (e + 1) % n]
        for a in range(2):
            for b in range(2):
                for c in range(2):
                    integral = (w * h / 2 * phi[:, a] * phi[:, b]).sum() * dphi[c]
                    ref[nodes[a], nodes[b], nodes[c]] -= integral
    sys = Burgers(n, 1, 0.1)
    np.testing.assert_allclose(sys.G.stencil_dense().numpy(), ref, rtol=0, atol=1e-15)
    G3 = np.einsum("il,ljk->ijk", np.linalg.inv(sys.M.numpy()), ref)
    np.testing.assert_allclose(sys.G.dense().numpy(), G3, rtol=0, atol=1e-12)


def test_structured_term_matches_dense(small):
    x, u = _randn(2, 3, 9, seed=1), _randn(2, 3, 3, seed=2)
    G3 = small.G.dense()
    torch.testing.assert_close(small.G(x), torch.einsum("ijk,...j,...k->...i", G3, x, x),
                               rtol=1e-12, atol=1e-12)
    ref = small.A + torch.einsum("ijk,...k->...ij", G3 + G3.transpose(1, 2), x)
    fx, fu = small.jacobians(x, u)
    torch.testing.assert_close(fx, ref, rtol=1e-12, atol=1e-12)
    ax, au = autograd_jacobians(small, x, u)
    torch.testing.assert_close(fx, ax, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(fu, au, rtol=0, atol=0)


def test_structured_projection_matches_kronecker_formula(small):
    n, r = 9, 4
    V = _randn(n, r, seed=3)
    W = _randn(n, r, seed=4)
    W = W @ torch.linalg.inv(V.mT @ W)
    rom = small.project(SimpleNamespace(V=V, W=W))
    ref = W.mT @ small.G.kron_matrix() @ torch.kron(V, V)
    torch.testing.assert_close(rom.G.kron_matrix(), ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rom.A, W.mT @ small.A @ V, rtol=1e-12, atol=1e-12)


def test_mean_and_energy_conservation():
    """1ᵀ M A x = 0, 1ᵀ M G(x⊗x) = -∫ z z_ξ = 0 and xᵀ M G(x⊗x) = -∫ z² z_ξ = 0."""
    sys = Burgers(40, 5, 0.05)
    x = _randn(6, 40, seed=5)
    one = torch.ones(40, dtype=F64)
    MAx, MGx = (x @ sys.A.mT) @ sys.M, sys.G(x) @ sys.M
    scale_a, scale_g = float(MAx.abs().max()), float(MGx.abs().max())
    assert float((MAx @ one).abs().max()) < 1e-13 * scale_a * 40
    assert float((MGx @ one).abs().max()) < 1e-13 * scale_g * 40
    assert float((MGx * x).sum(-1).abs().max()) < 1e-13 * scale_g * float(x.abs().max()) * 40
    assert scale_g > 1e-2  # the term is far from zero, the sums cancel


def test_A_is_M_symmetric_negative_semidefinite_with_one_zero_mode():
    n, eps = 32, 0.05
    sys = Burgers(n, 1, eps)
    MA, M = sys.M.numpy() @ sys.A.numpy(), sys.M.numpy()
    assert np.abs(MA - MA.T).max() < 1e-12 * np.abs(MA).max()
    lam, vec = scipy.linalg.eigh(0.5 * (MA + MA.T), M)  # A v = λ v, ascending
    # circulant closed form: λ(θ) = -ε (6/h²)(1 - cos θ)/(2 + cos θ), θ = 2πk/n
    theta = 2 * np.pi * np.arange(n) / n
    ref = np.sort(-eps * 6 * n**2 * (1 - np.cos(theta)) / (2 + np.cos(theta)))
    np.testing.assert_allclose(lam, ref, rtol=1e-10, atol=1e-10)
    assert np.sum(np.abs(lam) < 1e-9) == 1 and lam[-2] < -1.0
    np.testing.assert_allclose(vec[:, -1] / vec[0, -1], np.ones(n), rtol=1e-9)


def test_galerkin_inputs():
    n, m = 101, 5
    sys = Burgers(n, m)
    torch.testing.assert_close((sys.M @ sys.B).sum(0), torch.full((m,), 1 / m, dtype=F64),
                               rtol=1e-14, atol=0)
    # one control constant over the domain: B u = u (mass-matrix inverse of ∫ φ_i = h)
    torch.testing.assert_close(Burgers(10, 1).B[:, 0], torch.ones(10, dtype=F64),
                               rtol=1e-13, atol=0)
    # n = 3, m = 2: the boundary ξ = 1/2 cuts element [1/3, 2/3] in half
    F = (Burgers(3, 2).M @ Burgers(3, 2).B).numpy()
    h = 1 / 3
    np.testing.assert_allclose(F, h * np.array([[1 / 2, 1 / 2], [7 / 8, 1 / 8], [1 / 8, 7 / 8]]),
                               rtol=1e-14, atol=1e-16)


def test_point_sampled_inputs():
    """Original QQR: local node t gets χ_k at Gauss point t (of 5), no weight or shape function."""
    sys = Burgers(4, 2, input_matrix="point_sampled")
    # both sampled points (r = -0.906, -0.538) lie in the left half of each element
    F = (sys.M @ sys.B).numpy()
    np.testing.assert_allclose(F, [[1, 1], [2, 0], [1, 1], [0, 2]], rtol=1e-14, atol=1e-15)
    n, m = 101, 5
    point = Burgers(n, m, input_matrix="point_sampled")
    galerkin = Burgers(n, m)
    assert float((point.M @ point.B).sum()) == pytest.approx(2 * n, rel=1e-14)
    centres = (np.arange(m) + 0.5) / m * n  # node nearest each subinterval's centre
    i = np.round(centres).astype(int)
    k = np.arange(m)
    ratio = (point.B[i, k] / galerkin.B[i, k]).numpy()
    np.testing.assert_allclose(ratio, 2 * n, rtol=1e-4)  # ≈ 2/h = 202 inside a subinterval


def test_initial_conditions():
    n = 101
    xi = np.arange(n) / n
    sin = np.where(xi <= 0.5, 0.5 * np.sin(2 * np.pi * xi), 0)
    sin2 = np.where(xi <= 0.5, 0.5 * np.sin(2 * np.pi * xi) ** 2, 0)
    x_sin, x_sin2 = Burgers(n).x0.numpy(), Burgers(n, z0="sin2").x0.numpy()
    assert np.abs(x_sin - sin).max() < 3e-3  # kink at 1/2 inside an element
    assert np.abs(x_sin2 - sin2).max() < 4e-4
    assert np.abs(x_sin - sin2).max() > 0.1
    # the L2 projection reproduces a finite-element function exactly
    vals = np.cos(2 * np.pi * xi) + xi * (1 - xi) * 3

    def interpolant(points):
        return np.interp(points, np.append(xi, 1.0), np.append(vals, vals[0]))

    np.testing.assert_allclose(Burgers(n, z0=interpolant).x0.numpy(), vals, rtol=0, atol=1e-13)


def test_large_n_is_structured_and_cheap():
    n = 801
    sys = Burgers(n)
    assert sum(b.numel() for b in sys.buffers()) < 6 * n * n  # A, C, M, K, M⁻¹ and vectors
    assert isinstance(sys.G, PeriodicStencilTerm)
    x, u = 0.1 * _randn(2, n, seed=6), _randn(2, 5, seed=7)
    f = sys(x, u)
    fx, fu = sys.jacobians(x, u)
    assert f.shape == (2, n) and fx.shape == (2, n, n) and fu.shape == (2, n, 5)
    J = fx[0] - sys.A  # M⁻¹ times a cyclic tridiagonal matrix
    T = (sys.M @ J).numpy()
    band = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    assert np.abs(T[(band > 1) & (band < n - 1)]).max() < 1e-13 * np.abs(T).max()


def test_float32():
    sys = Burgers(16, 2, 0.05, dtype=torch.float32)
    assert all(b.dtype == torch.float32 for b in sys.buffers())
    ref = Burgers(16, 2, 0.05)
    x, u = _randn(3, 16, seed=8), _randn(3, 2, seed=9)
    torch.testing.assert_close(sys(x.float(), u.float()).double(), ref(x, u), rtol=1e-4,
                               atol=1e-4)


@pytest.mark.parametrize(
    "kwargs, message",
    [(dict(viscosity=0.0), r"viscosity must be a finite number > 0, got 0.0"),
     (dict(n=2), r"n must be an integer >= 3, got 2"),
     (dict(m=1.5), r"m must be an integer >= 1, got 1.5"),
     (dict(input_matrix="lumped"), r"input_matrix must be one of .*'lumped'"),
     (dict(z0="cos"), r"z0 must be a callable or one of \['sin', 'sin2'\], got 'cos'"),
     (dict(z0=lambda xi: np.zeros(3)), r"z0 must map an array of points to finite values"),
     (dict(quadrature=1), r"quadrature must be an integer >= 2")],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Burgers(**kwargs)


# Cole-Hopf: z = -2ε θ_ξ/θ with θ_t = ε θ_ξξ.  For z0 = a sin(2πξ), θ0 = exp(a cos(2πξ)/(4πε))
# up to a constant, whose Fourier coefficients are modified Bessel functions I_k(a/(4πε)).
AMPLITUDE, NU, T_END = 0.5, 0.05, 0.5


def cole_hopf(xi: np.ndarray, t: float, eps: float = NU, terms: int = 40) -> np.ndarray:
    beta = AMPLITUDE / (4 * np.pi * eps)
    k = np.arange(1, terms + 1)[:, None]
    c = ive(k, beta) * np.exp(-4 * np.pi**2 * k**2 * eps * t)  # scaled I_k: the scale cancels
    num = 8 * np.pi * eps * np.sum(k * c * np.sin(2 * np.pi * k * xi), 0)
    return num / (ive(0, beta) + 2 * np.sum(c * np.cos(2 * np.pi * k * xi), 0))


def l2_error(x: np.ndarray, t: float) -> float:
    """‖Σ x_j φ_j - z(·, t)‖_L2 by 6-point Gauss quadrature per element."""
    n = len(x)
    r, w = np.polynomial.legendre.leggauss(6)
    xi = (np.arange(n)[:, None] + (1 + r) / 2) / n
    zh = x[:, None] * (1 - r) / 2 + np.roll(x, -1)[:, None] * (1 + r) / 2
    diff = zh - cole_hopf(xi.ravel(), t).reshape(xi.shape)
    return float(np.sqrt(np.sum(diff**2 * w / (2 * n))))


def test_cole_hopf_reference_at_t0():
    xi = np.linspace(0, 1, 37)
    np.testing.assert_allclose(cole_hopf(xi, 0.0), AMPLITUDE * np.sin(2 * np.pi * xi), atol=1e-13)


@pytest.fixture
def one_thread():
    # many tiny matvecs: two BLAS threads on a shared 2-core box can cost ~1000x (measured)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _simulate(n: int) -> np.ndarray:
    sys = Burgers(n, 1, NU, z0=lambda xi: AMPLITUDE * np.sin(2 * np.pi * xi))
    u = torch.zeros(1, dtype=F64)

    def rhs(t, x):
        return sys(torch.from_numpy(x), u).numpy()

    def jac(t, x):
        return sys.jacobians(torch.from_numpy(x), u)[0].numpy()

    sol = solve_ivp(rhs, (0, T_END), sys.x0.numpy(), method="Radau", jac=jac, rtol=1e-10,
                    atol=1e-12)
    assert sol.success
    return sol.y[:, -1]


def test_converges_to_cole_hopf_at_second_order(one_thread):
    """ε = 0.05, T = 0.5, no control.  Measured (Radau, rtol 1e-10):
    n = 16, 32, 64, 128: L2 errors 1.926e-3, 4.854e-4, 1.216e-4, 3.041e-5; fitted order 1.995."""
    ns = np.array([16, 32, 64, 128])
    errors = np.array([l2_error(_simulate(n), T_END) for n in ns])
    order = -np.polyfit(np.log(ns), np.log(errors), 1)[0]
    assert 1.8 <= order <= 2.3, (order, errors)
    assert errors[-1] < 4e-5, errors
    np.testing.assert_allclose(errors, [1.926e-3, 4.854e-4, 1.216e-4, 3.041e-5], rtol=2e-3)
