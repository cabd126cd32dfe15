"""float32 backward Euler (dense Newton path): the Newton tolerance has a floor at the
dtype's rounding level (``dynamics.newton_tolerance``), so float32 members converge."""

import torch

import torch_ilqr as ti
from torch_ilqr.dynamics import newton_tolerance

EPS32 = torch.finfo(torch.float32).eps
N, DT = 60, 0.05


def _dynamics():
    return ti.discretize(ti.systems.InvertedPendulum(), DT, "backward_euler")


def _inputs(dtype):
    # exact in float32: the two rollouts start from the same numbers
    return torch.tensor([3.0, 0.0], dtype=dtype), torch.full((N, 1), 0.25, dtype=dtype)


def test_float32_backward_euler_rollout_agrees_with_float64():
    dyn = _dynamics()
    X32 = dyn.rollout(*_inputs(torch.float32))
    x0, U = _inputs(torch.float64)
    X64 = dyn.rollout(x0, U)
    assert bool(torch.isfinite(X32).all())
    # error bound, step by step: e_{k+1} <= ‖A_k‖ (e_k + 10 tol_k) + eps32 |x_{k+1}|, with
    # A_k = (I − dt f_y)⁻¹ = dx⁺/dx (it maps both the carried error and the accepted
    # residual, <= 10 tol_k, to y) and tol_k the float32 Newton tolerance at x_k
    A, _ = dyn.linearize(X64, U)
    fy = dyn.system.jacobians(X64[1:], U)[0]
    bound = torch.zeros(())
    for k in range(N):
        xk = X64[k].abs().max().float()
        tol = newton_tolerance(dyn.newton_tol, xk, float(DT * torch.linalg.matrix_norm(
            fy[k], float("inf"))))
        normA = float(torch.linalg.matrix_norm(A[k], float("inf")))
        bound = normA * (bound + 10.0 * float(tol)) + EPS32 * float(X64[k + 1].abs().max())
        assert float((X32[k + 1].double() - X64[k + 1]).abs().max()) <= bound, k


def test_float32_backward_euler_solve_converges_like_float64():
    dyn, tol = _dynamics(), 1e-5
    results = {}
    for dtype in (torch.float32, torch.float64):
        cost = ti.QuadraticCost(torch.zeros(2, 2, dtype=dtype), 1e-3 * torch.eye(1, dtype=dtype),
                                torch.eye(2, dtype=dtype))
        x0, _ = _inputs(dtype)
        results[dtype] = ti.ILQR(dyn, cost, tol=tol, line_search=True).solve(
            x0, torch.zeros(N, 1, dtype=dtype))
    r32, r64 = results[torch.float32], results[torch.float64]
    assert int(r32.status) == int(ti.Status.CONVERGED), r32.summary()
    assert int(r64.status) == int(ti.Status.CONVERGED), r64.summary()
    # each stops once J changes by <= tol J: both costs lie within the stopping rule's scale
    assert abs(float(r32.cost) - float(r64.cost)) <= 10 * tol * float(r64.cost)


def test_the_tolerance_floor_follows_the_dtype():
    x = torch.tensor([2.0])  # 1 + max|x| = 3
    t32 = newton_tolerance(1e-12, x.float(), 0.5)
    t64 = newton_tolerance(1e-12, x.double(), 0.5)
    assert t32.dtype == torch.float32 and t64.dtype == torch.float64
    assert float(t32) >= 3.5 * 3.0 * EPS32 * (1 - EPS32)  # the float32 floor: eps (3 + 0.5)
    assert float(t64) == 1e-12 * 3.0  # float64: the requested tolerance is above the floor
