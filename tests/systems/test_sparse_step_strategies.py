"""The backward-Euler step strategies of ``sparse_backward_euler`` (chord with Hairer–Wanner
refresh, Newton–Krylov, the Pardiso backend) against the exact-Newton SuperLU path."""

import numpy as np
import pytest
import scipy.sparse as sp
import torch

import torch_ilqr as ti
from torch_ilqr.systems import SparseQuadraticSystem
from torch_ilqr.systems import sparse_backward_euler as sbe
from torch_ilqr.systems.sparse_backward_euler import SparseBackwardEulerNewton

N, M = 40, 3
STEPS, DT = 15, 0.02
BACKENDS = ["superlu"] + (["pardiso"] if sbe.pardiso_available() else [])


def random_model(n=N, m=M, seed=0, quadratic=1.0):
    """A stable-ish random sparse model with a non-symmetric mass matrix."""
    rng = np.random.default_rng(seed)
    A = sp.random(n, n, density=0.08, random_state=seed) - 4.0 * sp.identity(n)
    E = 2.0 * sp.identity(n) + 0.2 * sp.random(n, n, density=0.05, random_state=seed + 1)
    nnz = 6 * n
    H = sp.coo_matrix((quadratic * rng.standard_normal(nnz),
                       (rng.integers(0, n, nnz), rng.integers(0, n * n, nnz))), shape=(n, n * n))
    return SparseQuadraticSystem(A, H, rng.standard_normal((n, m)), E=E)


def rollout(system, mode, backend, x0, U, newton_max_iter=50):
    newton = SparseBackwardEulerNewton(system, DT, mode=mode, backend=backend)
    system._newton = ((DT, "auto"), newton)
    dyn = ti.discretize(system, DT, "backward_euler", newton_max_iter=newton_max_iter)
    return dyn.rollout(x0, U), dyn, newton


def inputs(batch=2, scale=0.6):
    torch.manual_seed(1)
    return (scale * torch.randn(batch, N, dtype=torch.float64),
            scale * torch.randn(batch, STEPS, M, dtype=torch.float64))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("mode", ["chord", "newton_krylov", "newton"])
def test_strategies_give_the_exact_newton_trajectory(mode, backend):
    system = random_model()
    x0, U = inputs()
    X_ref, dyn, _ = rollout(system, "newton", "superlu", x0, U)
    X, _, newton = rollout(random_model(), mode, backend, x0, U)
    # each path stops its step within tol = newton_tol (1 + max|x|) of the step's solution;
    # the step maps contract here (A = -4 I + small), so the errors add over the steps
    tol = 2 * STEPS * dyn.newton_tol * (1 + float(X_ref.abs().max()))
    assert torch.isfinite(X).all()
    assert (X - X_ref).abs().max() <= tol
    assert newton.factorizations >= 1


def test_chord_reuses_its_factor_over_steps_on_a_mild_model():
    system = random_model(quadratic=0.1)
    x0, U = inputs(batch=1, scale=0.1)
    _, dyn, newton = rollout(system, "chord", "superlu", x0, U)
    # θ stays below THETA_REFRESH: the first factor serves every step
    assert newton.factorizations == 1
    assert dyn.newton_iterations >= STEPS


def test_chord_refreshes_when_the_contraction_degrades(monkeypatch):
    x0, U = inputs(batch=1)
    _, _, lazy = rollout(random_model(), "chord", "superlu", x0, U)
    monkeypatch.setattr(sbe, "THETA_REFRESH", 0.0)  # every measured rate counts as degraded
    _, _, eager = rollout(random_model(), "chord", "superlu", x0, U)
    assert eager.factorizations > lazy.factorizations
    assert eager.factorizations >= STEPS - 1


def test_chord_reports_non_convergence_as_nan():
    system = random_model(quadratic=50.0)
    newton = SparseBackwardEulerNewton(system, 1.0, mode="chord")
    system._newton = ((1.0, "auto"), newton)
    dyn = ti.discretize(system, 1.0, "backward_euler", newton_max_iter=2)
    y = dyn.step(10.0 * torch.ones(N, dtype=torch.float64), torch.zeros(M, dtype=torch.float64))
    assert torch.isnan(y).all()


def test_newton_pattern_keeps_cancelling_entries():
    """M(y) keeps the pattern of M₀ ∪ P when values cancel (a reused symbolic factorization
    needs one pattern), and equals E − dt (A + J_q(y))."""
    system = random_model()
    M0 = (system.E - DT * system.A_sparse).tocsc()
    pattern = sbe.NewtonPattern(M0, system.kron, DT)
    y = np.random.default_rng(3).standard_normal((N, 1))
    K = system.kron.values(y)[:, 0]
    expected = sbe.newton_matrix(M0, system.kron, DT, K)
    assert abs(pattern.matrix(K) - expected).max() <= 4 * np.finfo(float).eps * abs(
        expected).max()
    zero = pattern.matrix(np.zeros_like(K))
    assert zero.nnz == pattern.indices.size  # explicit zeros stay
    assert abs(zero - M0).max() == 0.0


def test_bad_mode_and_backend_are_refused():
    system = random_model()
    with pytest.raises(ValueError, match="mode must be"):
        SparseBackwardEulerNewton(system, DT, mode="bogus")
    with pytest.raises(ValueError, match="backend must be"):
        SparseBackwardEulerNewton(system, DT, backend="bogus")


@pytest.mark.skipif(not sbe.pardiso_available(), reason="needs the optional pypardiso")
def test_pardiso_factor_solves_and_refuses_when_overwritten():
    rng = np.random.default_rng(0)
    A = (sp.random(30, 30, density=0.2, random_state=0) + 5 * sp.identity(30)).tocsr()
    b = rng.standard_normal(30)
    factorizer = sbe.PardisoFactorizer("M")
    F = factorizer(A)
    dense = A.toarray()
    # a backward-stable solve: error <= c n eps cond(A) |x|, cond(A) ~ 2 here
    tol = 30 * 30 * np.finfo(float).eps * np.linalg.cond(dense) * 10
    assert np.abs(F.solve(b) - np.linalg.solve(dense, b)).max() <= tol
    assert np.abs(F.solve(b, "T") - np.linalg.solve(dense.T, b)).max() <= tol
    factorizer(2.0 * A)
    with pytest.raises(RuntimeError, match="overwritten"):
        F.solve(b)
