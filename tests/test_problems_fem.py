"""The scikit-fem 2-D problems: assembly against closed-form P1 element integrals, the dense
twin of the model, invariants of the PDEs, and the reduction + iLQR pipeline at small n."""

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.systems import QuadraticSystem

pytest.importorskip("skfem", reason="the 2-D FEM problems need scikit-fem (extra 'fem')")

EPS = torch.finfo(torch.float64).eps
N_SIDE = 12  # n = 100 interior states


def _element_geometry(mesh):
    """|T| (e,) and the constant gradients ∇λ_a (e, 3, 2) of the barycentric coordinates."""
    p = mesh.p[:, mesh.t]  # (2, 3, e)
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    det = d1[0] * d2[1] - d1[1] * d2[0]
    g1 = np.stack([d2[1], -d2[0]]) / det
    g2 = np.stack([-d1[1], d1[0]]) / det
    grads = np.stack([-g1 - g2, g1, g2], axis=1).transpose(2, 1, 0)  # (e, 3, 2)
    return 0.5 * np.abs(det), grads


def _closed_form_tensor(problem, kind: str, c=None) -> np.ndarray:
    """The interior (n, n, n) tensor from the exact P1 integrals ∫_T λ_a λ_b = |T|(1+δ_ab)/12,
    ∫_T λ_a λ_b λ_c = 2|T| a! b! c! / (a+b+c+2)! (in multiplicities)."""
    fem = problem.fem
    area, grads = _element_geometry(fem.mesh)
    full = np.zeros((fem.n_all,) * 3)
    pair = (np.ones((3, 3)) + np.eye(3)) / 12
    triple = np.empty((3, 3, 3))
    for a in range(3):
        for b in range(3):
            for d in range(3):
                counts = np.bincount([a, b, d], minlength=3)
                triple[a, b, d] = 2 * np.prod([math.factorial(k) for k in counts]) / 120
    for e, tri in enumerate(fem.mesh.t.T):
        if kind == "fisher":
            local = triple * area[e]
        else:
            cg = grads[e] @ c  # c·∇λ_a
            local = -0.5 * area[e] * (pair[:, :, None] * cg[None, None, :]
                                      + pair[:, None, :] * cg[None, :, None])
        full[np.ix_(tri, tri, tri)] += local
    idx = fem.interior
    return full[np.ix_(idx, idx, idx)]


@pytest.fixture(scope="module")
def burgers():
    return ti.problems_fem.burgers2d(n_side=N_SIDE, horizon=40)


@pytest.fixture(scope="module")
def fisher():
    return ti.problems_fem.fisher2d(n_side=N_SIDE, horizon=40, diffusion=0.01, rate=1.0)


def test_trilinear_forms_match_closed_form_integrals(burgers, fisher):
    n = burgers.system.state_dim
    c = np.array([1.0, 1.0]) / math.sqrt(2)
    ref = _closed_form_tensor(burgers, "burgers", c)
    G3 = burgers.system.quadratic.dense().numpy()
    sym = 0.5 * (G3 + G3.transpose(0, 2, 1))  # the stored term keeps j <= k: compare sym parts
    ref_sym = 0.5 * (ref + ref.transpose(0, 2, 1))
    # quadrature of order 3 is exact for these degree-2/3 polynomials: rounding only
    assert np.abs(sym - ref_sym).max() <= 100 * EPS * np.abs(ref).max()
    ref_f = -1.0 * _closed_form_tensor(fisher, "fisher")
    G3f = fisher.system.quadratic.dense().numpy()
    assert np.abs(0.5 * (G3f + G3f.transpose(0, 2, 1)) - ref_f).max() <= 100 * EPS * np.abs(
        ref_f).max()
    assert G3.shape == (n, n, n)


def _dense_twin(system) -> QuadraticSystem:
    Einv = np.linalg.inv(system.E.toarray())
    G3 = system.quadratic.dense().numpy()
    n = system.state_dim
    return QuadraticSystem(Einv @ system.A_sparse.toarray(),
                           torch.as_tensor(Einv @ G3.reshape(n, n * n)),
                           Einv @ system.B.numpy())


@pytest.mark.parametrize("name", ["burgers", "fisher"])
def test_model_matches_its_dense_twin(name, request):
    problem = request.getfixturevalue(name)
    sparse = problem.system
    dense = _dense_twin(sparse)
    kappa = float(np.linalg.cond(sparse.E.toarray()))
    n, m = sparse.state_dim, sparse.control_dim
    x = problem.x0 + 0.1 * torch.randn(3, n, dtype=torch.float64)
    u = torch.randn(3, m, dtype=torch.float64)
    f = dense(x, u)
    # E⁻¹ rhs two ways (LU solve vs explicit inverse): ~ n eps κ(E) max|f|
    assert (sparse(x, u) - f).abs().max() <= n * EPS * kappa * f.abs().max()
    (fx, _), (gx, _) = sparse.jacobians(x, u), dense.jacobians(x, u)
    assert (fx - gx).abs().max() <= n * EPS * kappa * gx.abs().max()
    U = 0.5 * torch.randn(20, m, dtype=torch.float64)
    X = problem.dynamics.rollout(problem.x0, U)
    Xd = ti.discretize(dense, problem.dt, "backward_euler").rollout(problem.x0, U)
    # both Newton solves stop at 1e-12 (1 + max|x|) per step; errors add over 20 steps
    assert (X - Xd).abs().max() <= 2 * 20 * 1e-12 * (1 + float(Xd.abs().max()))


def test_burgers_convection_does_no_work_and_energy_decays(burgers):
    s = burgers.system
    x = torch.randn(5, s.state_dim, dtype=torch.float64)
    work = (x * s.quadratic(x)).sum(-1)
    # x^T H (x ⊗ x) = ⅔ ∮ z³ c·n = 0 on the walls; rounding ~ eps Σ|H| max|x|³
    bound = 100 * EPS * float(s.quadratic.values.abs().sum()) * float(x.abs().max()) ** 3
    assert work.abs().max() <= bound
    # backward Euler with no input: x⁺ᵀE x⁺ − x⁺ᵀE x = dt x⁺ᵀ A x⁺ <= 0, so ‖x‖_E never grows
    X = burgers.dynamics.rollout(burgers.x0, burgers.zero_controls())
    E = torch.as_tensor(s.E.toarray())
    energy = torch.einsum("ki,ij,kj->k", X, E, X)
    assert (energy[1:] <= energy[:-1] * (1 + 1e-12)).all()
    assert energy[-1] < energy[0]


def test_fisher_linearization_is_unstable_with_the_expected_eigenvalue(fisher):
    s = fisher.system
    import scipy.linalg

    K = (fisher.system.A_sparse - 1.0 * s.E).toarray() / -0.01  # A = -D K + ρ M
    lam = scipy.linalg.eigh(K, s.E.toarray(), eigvals_only=True)
    # Galerkin eigenvalues bound the exact λ₁ = 2π² from above; P1 error O(h²) ~ 2 % here
    assert 2 * math.pi**2 <= lam[0] <= 1.05 * 2 * math.pi**2
    top = scipy.linalg.eigvals(s.A_sparse.toarray(), s.E.toarray()).real.max()
    assert abs(top - (1.0 - 0.01 * lam[0])) <= 1e-10 and top > 0


@pytest.mark.parametrize("name", ["burgers", "fisher"])
def test_reduce_and_control_the_full_model(name, request):
    problem = request.getfixturevalue(name)
    projection = ti.problems.balance(problem, "lqgbt", order=6)
    rom = ti.problems.reduce(problem, projection)
    assert rom.system.state_dim == 6
    result = rom.solver().solve(rom.x0, rom.zero_controls())
    U = result.U.reshape(problem.horizon, -1)
    free = problem.cost.evaluate(problem.dynamics.rollout(problem.x0, problem.zero_controls()),
                                 problem.zero_controls())
    controlled = problem.cost.evaluate(problem.dynamics.rollout(problem.x0, U), U)
    assert float(controlled) < float(free)


def test_ilqr_runs_on_the_full_model_at_small_n():
    problem = ti.problems_fem.fisher2d(n_side=7, horizon=20)  # n = 25
    result = problem.solver(max_iter=5).solve(problem.x0, problem.zero_controls())
    free = problem.cost.evaluate(problem.dynamics.rollout(problem.x0, problem.zero_controls()),
                                 problem.zero_controls())
    assert float(result.cost.reshape(())) < float(free)


def test_core_import_does_not_need_skfem():
    code = "import sys, torch_ilqr; assert 'skfem' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_side"):
        ti.problems_fem.burgers2d(n_side=2)
    with pytest.raises(ValueError, match="viscosity"):
        ti.problems_fem.burgers2d(n_side=5, viscosity=0.0)
