"""Sign-function Lyapunov/Riccati solvers and rank-revealing factors, vs. residuals and SciPy."""

import numpy as np
import pytest
import scipy.linalg

from tests.reduction.lti_helpers import periodic_diffusion, random_stable
from torch_ilqr.reduction.gramians import (
    lyapunov_pair,
    psd_factor,
    solve_lyapunov,
    solve_riccati,
)

SIZES = [(4, 1, 1), (20, 3, 2), (60, 5, 4)]


def lyapunov_relres(A, X, W):
    """||A X + X A^T + W||_F / (2 ||A||_F ||X||_F + ||W||_F); pymor asserts < 1e-10."""
    r = np.linalg.norm(A @ X + X @ A.T + W)
    return r / (2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(W))


def riccati_relres(A, G, H0, X):
    """||A^T X + X A - X G X + H0||_F / (2 ||A||_F ||X||_F + ||X G X||_F + ||H0||_F)."""
    XGX = X @ G @ X
    r = np.linalg.norm(A.T @ X + X @ A - XGX + H0)
    scale = 2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(XGX) + np.linalg.norm(H0)
    return r / scale


@pytest.mark.parametrize("n, m, p", SIZES)
def test_lyapunov_pair_residuals_and_scipy(n, m, p):
    A, B, C = random_stable(n, m, p, seed=n)
    A0 = A.copy()
    P, Q = lyapunov_pair(A, B @ B.T, C.T @ C)
    assert np.array_equal(A, A0)  # inputs not mutated
    assert lyapunov_relres(A, P, B @ B.T) < 1e-10
    assert lyapunov_relres(A.T, Q, C.T @ C) < 1e-10
    P_ref = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-9 * np.abs(P_ref).max())
    np.testing.assert_allclose(solve_lyapunov(A, B @ B.T), P, rtol=0, atol=1e-13 * np.abs(P).max())


@pytest.mark.parametrize("eigenvalue", [0.0, 0.5])
def test_lyapunov_rejects_marginal_and_unstable(eigenvalue):
    A, B, _ = random_stable(6, 1, 1, seed=1)
    A = scipy.linalg.block_diag(eigenvalue, A)
    B = np.vstack([np.ones((1, 1)), B])
    with pytest.raises(ValueError, match="not stable"):
        solve_lyapunov(A, B @ B.T)


@pytest.mark.parametrize("n, m, p", SIZES)
@pytest.mark.parametrize("shift", [0.3, -0.3])  # stable; unstable but stabilizable
def test_riccati_residual_and_scipy(n, m, p, shift):
    A, B, C = random_stable(n, m, p, seed=n + 1, margin=shift)
    assert (np.linalg.eigvals(A).real.max() > 0) == (shift < 0)
    R = np.diag(np.linspace(0.5, 2.0, m))
    G = B @ np.linalg.solve(R, B.T)
    X = solve_riccati(A, G, C.T @ C)
    assert riccati_relres(A, G, C.T @ C, X) < 1e-10
    X_ref = scipy.linalg.solve_continuous_are(A, B, C.T @ C, R)
    np.testing.assert_allclose(X, X_ref, rtol=0, atol=1e-8 * np.abs(X_ref).max())
    assert np.linalg.eigvals(A - G @ X).real.max() < 0  # the stabilizing solution


def test_riccati_marginal_periodic_diffusion():
    A, B, C = periodic_diffusion(24, 3)
    X = solve_riccati(A.T, C.T @ C, B @ B.T)  # filter equation
    assert riccati_relres(A.T, C.T @ C, B @ B.T, X) < 1e-10
    assert np.linalg.eigvals(A - X @ C.T @ C).real.max() < 0


def test_riccati_not_stabilizable():
    # the unstable mode 1.0 is not reached by B
    A = np.diag([1.0, -1.0, -2.0])
    B = np.array([[0.0], [1.0], [1.0]])
    with pytest.raises(ValueError, match="stabiliz"):
        solve_riccati(A, B @ B.T, np.eye(3))


def test_riccati_undetectable_marginal():
    # the integrator is neither controlled nor observed: eigenvalue 0 of the Hamiltonian
    A = np.diag([0.0, -1.0])
    B = C = np.array([[0.0, 1.0]]).T
    with pytest.raises(ValueError, match="imaginary axis"):
        solve_riccati(A, B @ B.T, C @ C.T)


def test_psd_factor_semidefinite_and_zero():
    rng = np.random.default_rng(3)
    F0 = rng.standard_normal((10, 3))
    X = F0 @ F0.T  # rank 3: Cholesky fails
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(X - 1e-12 * np.eye(10))
    F = psd_factor(X, rtol=1e-12)
    assert F.shape == (10, 3)
    np.testing.assert_allclose(F @ F.T, X, rtol=0, atol=1e-12 * np.abs(X).max())
    assert np.all(np.diff(np.linalg.norm(F, axis=0)) <= 0)
    assert psd_factor(np.zeros((4, 4)), rtol=1e-12).shape == (4, 0)


def test_psd_factor_rejects_indefinite():
    with pytest.raises(ValueError, match="not positive semidefinite"):
        psd_factor(np.diag([1.0, -0.1]), rtol=1e-12)
