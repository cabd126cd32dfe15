"""The compiled backward-Euler rollout of small dense quadratic models (``dynamics.
compiled_rollout``) against its contract (each step's residual within the Newton tolerance)
and against the torch rollout, to a bound derived from the two paths' step tolerances."""

import copy

import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.dynamics import DiscreteDynamics
from torch_ilqr.dynamics import compiled_rollout as cr
from torch_ilqr.systems.quadratic import DenseQuadraticTerm

pytestmark = pytest.mark.skipif(cr._kernels() is None, reason="numba is not installed")
N, DT = 200, 0.02


def _model(n=6, m=2, seed=0, dtype=torch.float64, quad=0.3):
    g = torch.Generator().manual_seed(seed)
    M = torch.randn(n, n, generator=g, dtype=torch.float64) / n**0.5
    A = M - (torch.linalg.eigvals(M).real.max() + 0.5) * torch.eye(n, dtype=torch.float64)
    G = quad * torch.randn(n, n * n, generator=g, dtype=torch.float64) / n
    B = torch.randn(n, m, generator=g, dtype=torch.float64)
    system = ti.systems.QuadraticSystem(A, G, B, dtype=dtype)
    assert type(system.G) is DenseQuadraticTerm
    x0 = 0.5 * torch.randn(3, n, generator=g, dtype=torch.float64).to(dtype)
    U = 0.5 * torch.randn(3, N, m, generator=g, dtype=torch.float64).to(dtype)
    return ti.discretize(system, DT, "backward_euler"), x0, U


def _residual_and_tolerance(dyn, X, U):
    """Each step's max|y − x − dt f(y, u)| and the Newton tolerance it was solved to
    (10 newton_tolerance with the floor of ‖dt f_y(y)‖∞, the acceptance rule of both paths),
    evaluated in float64."""
    eps = torch.finfo(X.dtype).eps
    system = copy.deepcopy(dyn.system).to(torch.float64)
    X, U = X.double(), U.double()
    x, y = X[:, :-1], X[:, 1:]
    r = (y - x - dyn.dt * system(y, U)).abs().amax(-1)
    fy = system.jacobians(y, U)[0]
    bound = torch.linalg.matrix_norm(dyn.dt * fy, float("inf"))
    tol = torch.clamp(eps * (3 + bound), min=dyn.newton_tol) * (1 + x.abs().amax(-1))
    return r, 10 * tol, fy


def test_every_step_solves_the_backward_euler_equation():
    dyn, x0, U = _model()
    X = cr.rollout(dyn, x0, U)
    assert X.shape == (3, N + 1, 6) and torch.equal(X[:, 0], x0)
    r, tol, _ = _residual_and_tolerance(dyn, X, U)
    assert bool((r <= tol).all()), float((r / tol).max())


def test_agrees_with_the_torch_rollout_to_the_propagated_step_tolerance():
    """Both paths solve each step to max|r| <= tol_k (10 newton_tolerance), so each step's
    state is within L_k tol_k of the exact one, L_k = ‖(I − dt f_y)⁻¹‖∞ = ‖∂x_{k+1}/∂x_k‖∞;
    differences then grow by at most L_k per step: δ_{k+1} <= L_k (δ_k + 2 tol_k)."""
    dyn, x0, U = _model()
    X = cr.rollout(dyn, x0, U)
    ref = DiscreteDynamics.rollout(dyn, x0, U)
    _, tol, fy = _residual_and_tolerance(dyn, ref, U)
    eye = torch.eye(6, dtype=torch.float64)
    L = torch.linalg.matrix_norm(torch.linalg.inv(eye - dyn.dt * fy), float("inf"))
    bound = torch.zeros(3, dtype=torch.float64)
    for k in range(N):
        bound = L[:, k] * (bound + 2 * tol[:, k])
        assert bool(((X[:, k + 1] - ref[:, k + 1]).abs().amax(-1) <= bound).all()), k


def test_discretized_rollout_takes_the_compiled_path_where_it_applies():
    dyn, x0, U = _model()
    assert cr.applies(dyn, x0, U)
    assert torch.equal(dyn.rollout(x0, U), cr.rollout(dyn, x0, U))
    # one x0 for a batch of control sequences: leading dims broadcast
    assert torch.equal(dyn.rollout(x0[0], U), cr.rollout(dyn, x0[0].expand(3, -1), U))


def test_float32():
    dyn, x0, U = _model(dtype=torch.float32)
    X = cr.rollout(dyn, x0, U)
    assert X.dtype == torch.float32
    r, tol, _ = _residual_and_tolerance(dyn, X, U)
    assert bool((r <= tol).all()), float((r / tol).max())


def test_gradients_stay_on_autograd():
    dyn, x0, U = _model()
    U = U.clone().requires_grad_(True)
    assert not cr.applies(dyn, x0, U)
    X = dyn.rollout(x0, U)
    assert X.requires_grad
    with torch.no_grad():
        assert cr.applies(dyn, x0, U)


def test_models_it_does_not_cover_use_the_torch_path():
    dyn, x0, U = _model()
    assert not cr.applies(ti.discretize(dyn.system, DT, "rk4"), x0, U)
    sparse = ti.systems.QuadraticSystem(-torch.eye(20), torch.zeros(20, 400), torch.ones(20, 1))
    assert type(sparse.G) is not DenseQuadraticTerm
    assert not cr.applies(ti.discretize(sparse, DT, "backward_euler"), torch.zeros(20),
                          torch.zeros(N, 1))


def test_a_step_newton_cannot_reduce_falls_back_to_the_torch_path():
    # a strong quadratic term and a long step: the explicit-Euler start is far off and a plain
    # Newton step does not reduce max|r| (the torch path then takes Levenberg-Marquardt steps)
    dyn, x0, U = _model(quad=30.0)
    dyn = ti.discretize(dyn.system, 0.5, "backward_euler")
    x0, U = 3 * x0, 3 * U[:, :20]
    x0[1], U[1] = 1e-3 * x0[1], 1e-3 * U[1]  # a mild member the kernel keeps
    _, ok = cr._run(dyn, torch.cat([x0[:, None], torch.zeros(3, 20, 6, dtype=x0.dtype)], 1),
                    U, torch.empty(0, 0, 0, 0, dtype=x0.dtype), torch.empty(0, dtype=x0.dtype),
                    torch.empty(0, 0, 0, dtype=x0.dtype))
    assert ok.tolist() == [False, True, False]
    X = cr.rollout(dyn, x0, U)  # the handed-back members stepped by torch, exactly
    ref = DiscreteDynamics.rollout(dyn, x0, U)
    assert torch.allclose(X[[0, 2]], ref[[0, 2]], rtol=0, atol=0, equal_nan=True)
    assert torch.equal(X[1], cr.rollout(dyn, x0[1:2], U[1:2])[0])


def test_handed_back_members_of_a_forward_pass_run_through_torch(monkeypatch):
    from torch_ilqr.solvers import ilqr

    dyn, x0, U = _model(quad=30.0)
    dyn = ti.discretize(dyn.system, 0.5, "backward_euler")
    x0, U = 3 * x0, 3 * U[:, :20]
    x0[1], U[1] = 1e-3 * x0[1], 1e-3 * U[1]
    X = cr.rollout(dyn, x0, U)
    G = torch.zeros(3, 20, 2, 7, dtype=x0.dtype)
    Xf, Uf = ilqr._forward(dyn, X, U, G, 1.0, None)
    monkeypatch.setattr(cr, "applies", lambda *a: False)
    Xt, Ut = ilqr._forward(dyn, X, U, G, 1.0, None)
    assert torch.allclose(Xf[[0, 2]], Xt[[0, 2]], rtol=0, atol=0, equal_nan=True)
    assert torch.allclose(Uf, Ut, rtol=0, atol=0, equal_nan=True)


def _propagated_bound(dyn, X, U, K=None):
    """Bound on |X_compiled − X_torch| per step: each path solves a step to max|r| <= tol_k,
    within L_k tol_k of the exact step, and differences grow by L_k = ‖∂x_{k+1}/∂x_k‖∞ <=
    ‖(I − dt f_y)⁻¹‖∞ ‖I + dt B K_k‖∞ (K_k the feedback gains, none in open loop)."""
    _, tol, fy = _residual_and_tolerance(dyn, X, U)
    n = X.shape[-1]
    eye = torch.eye(n, dtype=torch.float64)
    L = torch.linalg.matrix_norm(torch.linalg.inv(eye - dyn.dt * fy), float("inf"))
    if K is not None:
        BK = dyn.system.B.double() @ K.double()
        L = L * torch.linalg.matrix_norm(eye + dyn.dt * BK, float("inf"))
    bounds, bound = [], torch.zeros(X.shape[0], dtype=torch.float64)
    for k in range(U.shape[1]):
        bound = L[:, k] * (bound + 2 * tol[:, k])
        bounds.append(bound)
    return torch.stack(bounds, 1)


def test_closed_loop_matches_the_torch_forward_pass(monkeypatch):
    from torch_ilqr.solvers import ilqr

    dyn, x0, U = _model()
    X = cr.rollout(dyn, x0, U)
    g = torch.Generator().manual_seed(3)
    G = 0.1 * torch.randn(3, N, 2, 7, generator=g, dtype=torch.float64)
    alpha = torch.tensor([1.0, 0.5, 0.25], dtype=torch.float64)
    Xc, Uc, ok = cr.closed_loop(dyn, X, U + 0.1, G, alpha)
    assert bool(ok.all())
    monkeypatch.setattr(cr, "applies", lambda *a: False)
    Xt, Ut = ilqr._forward(dyn, X, U + 0.1, G, alpha, None)
    bound = _propagated_bound(dyn, Xt, Ut, G[..., 1:])
    assert bool(((Xc[:, 1:] - Xt[:, 1:]).abs().amax(-1) <= bound).all())
    # u_t = U_t + α k_t + K_t δx_t: differences come from δx_t only
    du = (Uc - Ut).abs().amax(-1)
    Knorm = torch.linalg.matrix_norm(G[..., 1:], float("inf"))
    assert bool((du[:, 1:] <= Knorm[:, 1:] * bound[:, :-1] * (1 + 1e-12) + 1e-15).all())


def _solve(problem, monkeypatch=None):
    if monkeypatch is not None:
        monkeypatch.setattr(cr, "applies", lambda *a: False)
    solver = ti.ILQR(problem.dynamics, problem.cost, tol=1e-10, line_search=True,
                     time_parallel=False)
    return solver.solve(problem.x0, problem.zero_controls())


@pytest.mark.parametrize("orders", [(3,), (2, 3)], ids=["one ROM", "stacked"])
def test_sequential_solves_on_roms_equal_the_torch_path(orders, monkeypatch):
    """Same statuses and iterations; costs within 2 tol |J| (each run stops where its relative
    cost change is <= tol; the two runs differ by Newton-tolerance rounding, ~1e-13 here)."""
    from tests.beyond_helpers import tiny_burgers

    fom, _ = tiny_burgers(3)
    A, B, C = (M.numpy() for M in (fom.system.A, fom.system.B, fom.system.C))
    bts = [ti.reduction.balanced_truncation(A, B, C, r) for r in orders]
    rom = ti.problems.reduce(fom, bts if len(bts) > 1 else bts[0])
    x0 = rom.x0 if rom.x0.ndim == 2 else rom.x0[None]  # as the solver batches them
    assert cr.applies(rom.dynamics, x0, rom.zero_controls().expand(x0.shape[0], -1, -1))
    compiled = _solve(rom)
    torch_path = _solve(rom, monkeypatch)
    assert compiled.statuses() == torch_path.statuses()
    assert torch.equal(torch.as_tensor(compiled.iterations), torch.as_tensor(torch_path.iterations))
    J, Jt = torch.as_tensor(compiled.cost), torch.as_tensor(torch_path.cost)
    assert bool(((J - Jt).abs() <= 2e-10 * Jt.abs()).all())


def test_auto_mode_runs_covered_models_sequentially():
    """With its rollouts and backward pass compiled the sequential iteration is the faster one
    on these models (docs/time_parallel.md, "Choosing the mode"); an MPC warm start (X0) still
    goes time-parallel."""
    from tests.beyond_helpers import tiny_burgers

    _, rom = tiny_burgers(3)
    solver = ti.ILQR(rom.dynamics, rom.cost, tol=1e-10, line_search=True)
    assert cr.covers(rom.dynamics) and solver.mode == "auto"
    assert solver.choose_mode(1, "cpu") == "sequential"
    assert solver.choose_mode(1, "cpu", states=True) == "time-parallel"
    assert solver.solve(rom.x0, rom.zero_controls()).mode == "sequential"
    explicit = ti.discretize(rom.system, rom.dt, "euler")
    assert not cr.covers(explicit)
    assert ti.ILQR(explicit, rom.cost, line_search=True).choose_mode(1, "cpu") == "time-parallel"


def test_the_thesis_linearization_ablation_steps_compiled():
    """It steps as the wrapped dynamics (only its Jacobians differ), so its rollouts and
    forward passes are the compiled ones of the wrapped model."""
    from tests.beyond_helpers import tiny_burgers
    from torch_ilqr.dynamics.thesis import ThesisLinearization
    from torch_ilqr.solvers import ilqr

    _, rom = tiny_burgers(3)
    dyn = ThesisLinearization(rom.dynamics)
    assert cr.covers(dyn)
    x0, U = rom.x0[None], rom.zero_controls()[None]
    X = dyn.rollout(x0, U)
    assert torch.equal(X, cr.rollout(rom.dynamics, x0, U))
    g = torch.Generator().manual_seed(1)
    G = 0.1 * torch.randn(1, U.shape[1], U.shape[2], 1 + X.shape[-1], generator=g,
                          dtype=X.dtype)
    Xc, Uc, _ = cr.closed_loop(rom.dynamics, X, U, G, 0.5)
    Xf, Uf = ilqr._forward(dyn, X, U, G, 0.5, None)
    assert torch.equal(Xf, Xc) and torch.equal(Uf, Uc)
