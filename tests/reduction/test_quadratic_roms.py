"""POD, QB balanced truncation, operator inference and the energy-preserving quadratic term,
each against something independent (NumPy's SVD, the defining Lyapunov equations, BT, a known
system, the cubic invariant)."""

import numpy as np
import pytest
import scipy.linalg
import torch

from tests.reduction.lti_helpers import periodic_diffusion, random_stable
from torch_ilqr import reduction
from torch_ilqr.reduction.gramians import lyapunov_residual
from torch_ilqr.reduction.quadratic_balanced import quadratic_gramian_terms
from torch_ilqr.systems import Burgers


def low_rank_snapshots(n=60, k=40, rank=12, seed=0):
    rng = np.random.default_rng(seed)
    left, _ = np.linalg.qr(rng.standard_normal((n, rank)))
    return left @ np.diag(3.0 ** -np.arange(rank)) @ rng.standard_normal((rank, k))


def spd(n, seed):
    M = np.random.default_rng(seed).standard_normal((n, n))
    return M @ M.T / n + np.eye(n)


@pytest.mark.parametrize("method", ["svd", "snapshots"])
@pytest.mark.parametrize("weighted", [False, True])
def test_pod_basis_matches_numpy_svd(method, weighted):
    X = low_rank_snapshots()
    E = spd(X.shape[0], 1) if weighted else None
    proj = reduction.pod(X, 6, E=E, method=method)
    L = np.eye(X.shape[0]) if E is None else np.linalg.cholesky(E)
    U, s, _ = np.linalg.svd(L.T @ X)                  # independent: NumPy's SVD of L^T X
    ref = np.linalg.solve(L.T, U[:, :6])
    # subspace angles in the E inner product: compare L^T V with L^T ref
    angles = scipy.linalg.subspace_angles(L.T @ proj.V, L.T @ ref)
    assert angles.max() <= 1e-10
    G = proj.V.T @ (proj.V if E is None else E @ proj.V)
    np.testing.assert_allclose(G, np.eye(6), atol=1e-12)
    assert proj.W is proj.V or np.allclose(proj.W, proj.V, atol=1e-14)
    # squares to eps * s_1^2 (the method of snapshots computes them as eigenvalues)
    np.testing.assert_allclose(proj.singular_values[:12] ** 2, s[:12] ** 2, rtol=1e-10,
                               atol=1e-13 * s[0] ** 2)
    total = np.einsum("ij,ij->", X, X if E is None else E @ X)
    np.testing.assert_allclose((proj.singular_values**2).sum(), total, rtol=1e-12)
    assert proj.captured_energy(12) == pytest.approx(1.0, abs=1e-12)
    assert proj.captured_energy() == pytest.approx((s[:6] ** 2).sum() / (s**2).sum(), rel=1e-12)


def test_pod_checks_and_rank_cap():
    X = low_rank_snapshots(rank=3)
    with pytest.warns(reduction.ReductionWarning, match="numerical rank 3"):
        assert reduction.pod(X, 5).order == 3
    with pytest.raises(ValueError, match="method"):
        reduction.pod(X, 2, method="qr")
    with pytest.raises(ValueError, match="E must have shape"):
        reduction.pod(X, 2, E=np.eye(3))
    with pytest.raises(ValueError, match="no a-priori error bound"):
        reduction.pod(X, 2).error_bound()


def random_quadratic(n, seed, scale=0.3):
    rng = np.random.default_rng(seed)
    return scale * rng.standard_normal((n, n, n)) / n


def test_qbbt_gramians_solve_their_equations():
    A, B, C = random_stable(12, 2, 3, seed=3)
    G3 = random_quadratic(12, 4)
    gram = reduction.truncated_gramians(A, G3.reshape(12, 144), B, C)
    Gs = 0.5 * (G3 + G3.transpose(0, 2, 1))
    # the quadratic terms by explicit Kronecker products, independent of the einsum path
    H1 = Gs.reshape(12, 144)
    H2 = Gs.transpose(1, 0, 2).reshape(12, 144)   # mode 2: rows j, columns (i, k)
    reach = H1 @ np.kron(gram.P_linear, gram.P_linear) @ H1.T
    obs = H2 @ np.kron(gram.Q_linear, gram.P_linear) @ H2.T
    r1, o1 = quadratic_gramian_terms(Gs, gram.P_linear, gram.Q_linear)
    np.testing.assert_allclose(r1, reach, rtol=1e-12, atol=1e-14 * np.abs(reach).max())
    np.testing.assert_allclose(o1, obs, rtol=1e-12, atol=1e-14 * np.abs(obs).max())
    assert lyapunov_residual(A, gram.P_linear, B @ B.T) <= 1e-10
    assert lyapunov_residual(A.T, gram.Q_linear, C.T @ C) <= 1e-10
    assert lyapunov_residual(A, gram.P, B @ B.T + reach) <= 1e-10
    assert lyapunov_residual(A.T, gram.Q, C.T @ C + obs) <= 1e-10
    ref = scipy.linalg.solve_continuous_lyapunov(A, -(B @ B.T + reach))
    np.testing.assert_allclose(gram.P, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())


@pytest.mark.parametrize("system", ["stable", "marginal"])
def test_qbbt_with_zero_quadratic_term_is_bt(system):
    A, B, C = random_stable(15, 2, 3, seed=5) if system == "stable" else periodic_diffusion(16, 3)
    n = A.shape[0]
    bt = reduction.balanced_truncation(A, B, C, 6)
    qb = reduction.quadratic_balanced_truncation(A, np.zeros((n, n, n)), B, C, 6)
    assert qb.kind == "qbbt" and qb.num_exact == bt.num_exact
    finite = np.isfinite(bt.singular_values)
    np.testing.assert_allclose(qb.singular_values[finite][:10], bt.singular_values[finite][:10],
                               rtol=1e-9)
    assert scipy.linalg.subspace_angles(qb.V, bt.V).max() <= 1e-8
    assert scipy.linalg.subspace_angles(qb.W, bt.W).max() <= 1e-8
    np.testing.assert_allclose(qb.W.T @ qb.V, np.eye(6), atol=1e-10)


def test_qbbt_quadratic_term_changes_the_balancing_and_scale_checks():
    A, B, C = random_stable(10, 1, 2, seed=7)
    G3 = random_quadratic(10, 8, scale=3.0)
    bt = reduction.balanced_truncation(A, B, C, 4)
    qb = reduction.quadratic_balanced_truncation(A, G3, B, C, 4)
    assert np.all(qb.singular_values[:4] > bt.singular_values[:4])  # P_T >= P_l, Q_T >= Q_l
    with pytest.raises(ValueError, match="G must have shape"):
        reduction.quadratic_balanced_truncation(A, np.zeros((10, 10)), B, C, 4)
    with pytest.raises(ValueError, match="input_scale"):
        reduction.quadratic_balanced_truncation(A, G3, B, C, 4, input_scale=0.0)


def known_system(r=4, m=2, seed=11):
    rng = np.random.default_rng(seed)
    A = -np.eye(r) + 0.3 * rng.standard_normal((r, r))
    G3 = 0.2 * rng.standard_normal((r, r, r))
    return reduction.QuadraticOperators(A, 0.5 * (G3 + G3.transpose(0, 2, 1)),
                                        rng.standard_normal((r, m)))


def test_operator_inference_recovers_a_known_system_in_the_basis():
    truth = known_system()
    n, r, m = 30, 4, 2
    rng = np.random.default_rng(12)
    V, _ = np.linalg.qr(rng.standard_normal((n, r)))
    x = rng.standard_normal((200, r))               # noise-free FOM states V x in the basis
    u = rng.standard_normal((200, m))
    X = x @ V.T
    dX = truth.rhs(x, u) @ V.T                      # the FOM's exact derivatives
    fit = reduction.operator_inference(X @ V, dX @ V, u)
    scale = max(np.abs(truth.G3).max(), 1.0)
    np.testing.assert_allclose(fit.A, truth.A, atol=1e-10 * scale)
    np.testing.assert_allclose(fit.G3, truth.G3, atol=1e-10 * scale)
    np.testing.assert_allclose(fit.B, truth.B, atol=1e-10 * scale)


def test_operator_inference_from_backward_euler_trajectory_and_regularization_rule():
    truth = known_system(r=3, m=1, seed=2)
    dt, N = 0.01, 300
    t = np.arange(N) * dt
    U = 0.5 * np.sin(3 * t)[:, None]
    X = reduction.simulate_backward_euler(truth, np.array([0.3, -0.2, 0.1]), U, dt)
    states, ddts, inputs = reduction.backward_differences(X, U, dt)
    # backward Euler differences are exact derivatives at (x_{k+1}, u_k)
    np.testing.assert_allclose(ddts, truth.rhs(states, inputs), atol=1e-9)
    Uv = 0.4 * np.cos(2 * t)[:, None]
    Xv = reduction.simulate_backward_euler(truth, np.array([-0.1, 0.2, 0.0]), Uv, dt)
    best, scores = reduction.select_regularization(states, ddts, inputs, (Xv, Uv, dt),
                                                   grid=[1e-9, 1e-3, 1.0, 1e2])
    assert best.regularization == 1e-9 and scores[1e-9] <= 1e-6
    assert scores[1e2] > scores[1e-9]
    with pytest.raises(ValueError, match="derivatives must have"):
        reduction.operator_inference(states, ddts[:, :2], inputs)


def energy_integral(G3, x0, dt, steps):
    """||x||² along x' = q(x) by the implicit midpoint rule (conserves quadratic invariants)."""
    ops = reduction.QuadraticOperators(np.zeros((len(x0),) * 2), G3, np.zeros((len(x0), 1)))
    x, out = np.array(x0, float), []
    for _ in range(steps):
        y = x.copy()
        for _ in range(50):
            mid = 0.5 * (x + y)
            y_new = x + dt * ops.rhs(mid, np.zeros(1))
            if np.linalg.norm(y_new - y) <= 1e-15 * np.linalg.norm(y_new):
                break
            y = y_new
        x = y_new
        out.append(x @ x)
    return np.array(out)


def test_energy_preserving_term_conserves_the_norm():
    G3 = random_quadratic(6, 21, scale=2.0)
    x = np.random.default_rng(22).standard_normal((50, 6))
    assert np.abs(reduction.energy_rate(G3, x)).max() > 1e-2        # the raw term does not
    Gep = reduction.energy_preserving(G3)
    rate = np.abs(reduction.energy_rate(Gep, x)) / np.einsum("ij,ij->i", x, x) ** 1.5
    assert rate.max() <= 1e-14
    energy = energy_integral(Gep, x[0], 0.01, 200)
    np.testing.assert_allclose(energy, x[0] @ x[0], rtol=1e-12)
    # weighted: conserves x^T S x; the nearest such tensor changes only the symmetric part
    S = spd(6, 23)
    GS = reduction.energy_preserving(G3, S)
    assert np.abs(reduction.energy_rate(GS, x, S)).max() <= 1e-12 * np.abs(
        reduction.energy_rate(G3, x, S)).max()
    np.testing.assert_allclose(reduction.energy_preserving(Gep), Gep, atol=1e-15)


def relative_rate(G3, x, S=None):
    """|xᵀ S q(x)| / (||S x|| ||q(x)||): the cosine between the energy gradient and q."""
    q = np.einsum("abc,...b,...c->...a", G3, x, x)
    Sx = x if S is None else x @ S
    return np.abs(reduction.energy_rate(G3, x, S)) / (
        np.linalg.norm(Sx, axis=-1) * np.linalg.norm(q, axis=-1))


def test_burgers_galerkin_pod_conserves_and_petrov_galerkin_does_not():
    fom = Burgers(n=40, m=2)
    M = fom.M.numpy()
    rng = np.random.default_rng(3)
    X = rng.standard_normal((40, 30))
    proj = reduction.pod(X, 8, E=M).explicit()              # V^T M V = I, test basis M V
    Gr = fom.G.project(torch.from_numpy(proj.V), torch.from_numpy(proj.W)).numpy()
    x = rng.standard_normal((20, 8))
    assert relative_rate(Gr, x).max() <= 1e-13
    # Petrov-Galerkin BT.  Three input blocks: with two, both blocks are mirror images of
    # themselves about one point, every reachable state is even about it, the quadratic term
    # maps even states to odd ones and the (even) test basis annihilates it -- the ROM's
    # quadratic term is zero up to rounding and its "energy rate" a ratio of rounding noise.
    # Order 7 ends in a gap of the Hankel values (0.78 -> 0.15), so V, W are well determined;
    # the states are projections Wᵀz of fixed FOM states, so the rates do not depend on the
    # SVD's arbitrary column signs either: the rates below are properties of the model
    # (0.64 and 0.53, reproduced to 1e-13 under 1e-15 perturbations of A and other BLAS paths),
    # and non-conservation means a cosine >= 1e-2, far above the <= 1e-12 a conserving
    # term leaves through rounding.
    fom3 = Burgers(n=40, m=3)
    A, B, C = (t.numpy() for t in (fom3.A, fom3.B, fom3.C))
    bt = reduction.balanced_truncation(A, B, C, 7)
    Gb = fom3.G.project(torch.from_numpy(bt.V), torch.from_numpy(bt.W)).numpy()
    lifted = bt.V.T @ fom3.M.numpy() @ bt.V                  # the FOM energy of V x_r
    xb = rng.standard_normal((20, 40)) @ bt.W
    assert relative_rate(Gb, xb, lifted).max() > 1e-2
    assert relative_rate(Gb, xb).max() > 1e-2
    assert relative_rate(reduction.energy_preserving(Gb, lifted), xb, lifted).max() <= 1e-12
    assert relative_rate(reduction.energy_preserving(Gb), xb).max() <= 1e-13
