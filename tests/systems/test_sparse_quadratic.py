"""SparseQuadraticSystem against the dense QuadraticSystem of the same model (E⁻¹A, E⁻¹H, E⁻¹B),
finite differences, and its backward-Euler path against the dense Newton path."""

import numpy as np
import pytest
import scipy.sparse as sp
import torch

import torch_ilqr as ti
from torch_ilqr.systems import QuadraticSystem, SparseQuadraticSystem, sparse_quadratic
from torch_ilqr.systems.sparse_backward_euler import SparseBackwardEulerNewton

EPS = torch.finfo(torch.float64).eps
N, M = 40, 3


def random_model(n=N, m=M, seed=0):
    """A stable-ish random sparse model with a well-conditioned, non-symmetric mass matrix."""
    rng = np.random.default_rng(seed)
    A = sp.random(n, n, density=0.08, random_state=seed) - 4.0 * sp.identity(n)
    E = 2.0 * sp.identity(n) + 0.2 * sp.random(n, n, density=0.05, random_state=seed + 1)
    nnz = 6 * n
    H = sp.coo_matrix((rng.standard_normal(nnz),
                       (rng.integers(0, n, nnz), rng.integers(0, n * n, nnz))), shape=(n, n * n))
    B = rng.standard_normal((n, m))
    C = sp.random(2, n, density=0.3, random_state=seed + 2)
    return A, H, B, C, E


def dense_twin(A, H, B, E) -> QuadraticSystem:
    Einv = np.linalg.inv(E.toarray())
    return QuadraticSystem(Einv @ A.toarray(), torch.as_tensor(Einv @ H.toarray()), Einv @ B)


@pytest.fixture
def models():
    A, H, B, C, E = random_model()
    return SparseQuadraticSystem(A, H, B, C, E=E), dense_twin(A, H, B, E), E


def _cond(E) -> float:
    return float(np.linalg.cond(E.toarray()))


def test_forward_and_jacobians_match_dense(models):
    sparse, dense, E = models
    x = torch.randn(5, N, dtype=torch.float64)
    u = torch.randn(5, M, dtype=torch.float64)
    f = dense(x, u)
    # both evaluate E⁻¹ rhs in float64: rounding of an LU solve ~ n eps κ(E) |rhs|
    tol = N * EPS * _cond(E) * float(f.abs().max())
    assert (sparse(x, u) - f).abs().max() <= tol
    (fx, fu), (gx, gu) = sparse.jacobians(x, u), dense.jacobians(x, u)
    assert (fx - gx).abs().max() <= N * EPS * _cond(E) * float(gx.abs().max())
    assert (fu - gu).abs().max() <= N * EPS * _cond(E) * float(gu.abs().max())


def test_jacobian_matches_central_differences(models):
    sparse, _, _ = models
    x = torch.randn(N, dtype=torch.float64)
    u = torch.randn(M, dtype=torch.float64)
    fx, _ = sparse.jacobians(x, u)
    h = 1e-3
    cols = [(sparse(x + h * e, u) - sparse(x - h * e, u)) / (2 * h)
            for e in torch.eye(N, dtype=torch.float64)]
    fd = torch.stack(cols, dim=-1)
    # f is quadratic, so central differences are exact up to rounding: ~ eps max|f| / h
    scale = float(sparse(x, u).abs().max()) + float(fx.abs().max())
    assert (fd - fx).abs().max() <= 100 * EPS * scale / h


def test_torch_sparse_inputs_give_the_same_model(models):
    A, H, B, C, E = random_model()
    ref = SparseQuadraticSystem(A, H, B, C, E=E)
    At = torch.sparse_coo_tensor(np.vstack(A.tocoo().coords), A.tocoo().data, A.shape)
    Et = torch.as_tensor(E.toarray()).to_sparse_csr()
    other = SparseQuadraticSystem(At, H.tocsr(), B, C.toarray(), E=Et)
    x, u = torch.randn(3, N, dtype=torch.float64), torch.randn(3, M, dtype=torch.float64)
    assert torch.equal(ref.rhs(x, u), other.rhs(x, u)) or \
        (ref.rhs(x, u) - other.rhs(x, u)).abs().max() <= 10 * EPS * ref.rhs(x, u).abs().max()
    assert torch.allclose(ref.output(x), other.output(x), rtol=0, atol=10 * EPS * 10)


@pytest.mark.parametrize("mode", ["simplified", "newton"])
def test_backward_euler_rollout_and_jacobians_match_dense(models, mode):
    sparse, dense, E = models
    dt, steps = 0.02, 15
    sparse._newton = ((dt, "auto"), SparseBackwardEulerNewton(sparse, dt, mode=mode))
    dyn, ddyn = ti.discretize(sparse, dt, "backward_euler"), ti.discretize(dense, dt,
                                                                          "backward_euler")
    torch.manual_seed(1)
    x0 = 0.3 * torch.randn(2, N, dtype=torch.float64)
    U = 0.3 * torch.randn(2, steps, M, dtype=torch.float64)
    X, Xd = dyn.rollout(x0, U), ddyn.rollout(x0, U)
    # each path stops at newton_tol (1 + max|x|) = 1e-12 (1 + max|x|) per step; over the
    # steps the errors add (the step maps are contractive here: A = -4 I + small)
    tol = 2 * steps * dyn.newton_tol * (1 + float(Xd.abs().max()))
    assert torch.isfinite(X).all()
    assert (X - Xd).abs().max() <= tol
    assert dyn.newton_iterations >= steps
    (A1, B1), (A2, B2) = dyn.linearize(X, U), ddyn.linearize(X, U)
    # the same matrices (M⁻¹E, M⁻¹ dt B) by two LU solves: ~ n eps κ(M)
    assert (A1 - A2).abs().max() <= N * EPS * 10 * _cond(E)
    assert (B1 - B2).abs().max() <= N * EPS * 10 * _cond(E) * dt * 10


def test_matrix_free_linearization_matches_its_dense_form(models):
    sparse, _, _ = models
    x_next = 0.3 * torch.randn(4, N, dtype=torch.float64)
    lin = sparse.backward_euler_linearization(x_next, 0.05)
    A, B = lin.dense()
    v, w = torch.randn(4, N, dtype=torch.float64), torch.randn(4, M, dtype=torch.float64)
    tol = 1e-13 * (1 + float(A.abs().max()))  # a few LU solves in float64, κ ~ 10
    assert (lin.apply_A(v) - (A @ v[..., None])[..., 0]).abs().max() <= tol
    assert (lin.apply_B(w) - (B @ w[..., None])[..., 0]).abs().max() <= tol
    assert (lin.apply_A_transpose(v) - (A.mT @ v[..., None])[..., 0]).abs().max() <= tol
    assert (lin.apply_B_transpose(v) - (B.mT @ v[..., None])[..., 0]).abs().max() <= tol


def test_projection_matches_the_dense_kronecker_product(models):
    sparse, dense, E = models
    A, H, B, C, E = random_model()
    rng = np.random.default_rng(3)
    r = 6
    V, _ = np.linalg.qr(rng.standard_normal((N, r)))
    W = rng.standard_normal((N, r))
    W = W @ np.linalg.inv(V.T @ E.T @ W)  # Wᵀ E V = I: descriptor form
    proj = type("Projection", (), {"V": V, "W": W, "E": E})()
    rom = sparse.project(proj)
    G3 = H.toarray().reshape(N, N, N)
    Gr = np.einsum("ia,ijk,jb,kc->abc", W, G3, V, V)
    Gr = 0.5 * (Gr + Gr.transpose(0, 2, 1))
    scale = np.abs(W).max() * np.abs(V).max() ** 2 * np.abs(H.data).sum()
    assert np.abs(rom.G.dense().numpy() - Gr).max() <= 100 * EPS * scale
    assert np.abs(rom.A.numpy() - W.T @ A.toarray() @ V).max() <= 100 * EPS * N * 10
    # explicit form: Wᵀ V = I for the explicit model gives the same ROM with W_d = E⁻ᵀ W
    We = E.T @ W
    explicit = sparse.project(type("Projection", (), {"V": V, "W": We})())
    assert torch.allclose(explicit.A, rom.A, rtol=0, atol=1e-12)
    assert torch.allclose(explicit.W, rom.W, rtol=0, atol=1e-12)


def test_float32_rollout_converges_at_its_eps():
    A, H, B, C, E = random_model()
    s64 = SparseQuadraticSystem(A, H, B, C, E=E)
    s32 = SparseQuadraticSystem(A, H, B, C, E=E, dtype=torch.float32)
    x0 = 0.3 * torch.randn(N, dtype=torch.float64)
    U = 0.3 * torch.randn(10, M, dtype=torch.float64)
    X64 = ti.discretize(s64, 0.02, "backward_euler").rollout(x0, U)
    X32 = ti.discretize(s32, 0.02, "backward_euler").rollout(x0.float(), U.float())
    assert X32.dtype == torch.float32 and torch.isfinite(X32).all()
    # float32 inputs and a tolerance floored at eps32 κ: errors ~ steps · 1e2 eps32 |x|
    assert (X32.double() - X64).abs().max() <= 10 * 100 * torch.finfo(torch.float32).eps * (
        1 + float(X64.abs().max()))


def test_identity_mass_and_identity_output():
    A, H, B, _, _ = random_model()
    s = SparseQuadraticSystem(A, H, B)
    x, u = torch.randn(N, dtype=torch.float64), torch.randn(M, dtype=torch.float64)
    assert torch.equal(s.output(x), x)
    ref = A.toarray() @ x.numpy() + H.toarray() @ np.kron(x.numpy(), x.numpy()) + B @ u.numpy()
    assert np.abs(s(x, u).numpy() - ref).max() <= 100 * EPS * np.abs(ref).max()


def test_bad_input_gets_clear_errors():
    A, H, B, C, E = random_model()
    with pytest.raises(ValueError, match="E must have shape"):
        SparseQuadraticSystem(A, H, B, E=sp.random(N, N + 1, density=0.1))
    with pytest.raises(ValueError, match="H must have shape"):
        SparseQuadraticSystem(A, sp.random(N, N, density=0.1), B)
    with pytest.raises(ValueError, match="A must be a square"):
        SparseQuadraticSystem(sp.random(N, N + 2, density=0.1), H, B)
    bad = A.tocsr(copy=True)
    bad.data[0] = np.nan
    with pytest.raises(ValueError, match="A must be finite"):
        SparseQuadraticSystem(bad, H, B)
    with pytest.raises(ValueError, match="B must have shape"):
        SparseQuadraticSystem(A, H, B[:-1])
    with pytest.raises(ValueError, match="C must have shape"):
        SparseQuadraticSystem(A, H, B, np.ones((2, N + 1)))
    singular = SparseQuadraticSystem(A, H, B, E=sp.diags(np.r_[np.ones(N - 1), 0.0]))
    with pytest.raises(ValueError, match="E is singular"):
        singular(torch.zeros(N, dtype=torch.float64), torch.zeros(M, dtype=torch.float64))


def test_dense_jacobians_are_refused_at_large_n(monkeypatch):
    A, H, B, C, E = random_model()
    s = SparseQuadraticSystem(A, H, B, C, E=E)
    monkeypatch.setattr(sparse_quadratic, "DENSE_JACOBIAN_MAX", N - 1)
    with pytest.raises(ValueError, match="DENSE_JACOBIAN_MAX"):
        s.jacobians(torch.zeros(N, dtype=torch.float64), torch.zeros(M, dtype=torch.float64))


def test_non_convergence_gives_nan_not_garbage():
    A, H, B, C, E = random_model()
    s = SparseQuadraticSystem(A, 50.0 * H, B, C, E=E)
    dyn = ti.discretize(s, 1.0, "backward_euler", newton_max_iter=2)
    y = dyn.step(10.0 * torch.ones(N, dtype=torch.float64), torch.zeros(M, dtype=torch.float64))
    assert torch.isnan(y).all()


def test_simplified_newton_converges_without_falling_back_on_a_mild_model():
    A, H, B, C, E = random_model()
    s = SparseQuadraticSystem(A, 0.1 * H, B, C, E=E)
    newton = SparseBackwardEulerNewton(s, 0.01, mode="simplified")
    s._newton = ((0.01, "auto"), newton)
    dyn = ti.discretize(s, 0.01, "backward_euler")
    X = dyn.rollout(0.1 * torch.ones(N, dtype=torch.float64),
                    torch.zeros(5, M, dtype=torch.float64))
    assert torch.isfinite(X).all()
    assert newton.factorizations == 0  # the chord iteration alone converged
    assert newton.solves > 0
