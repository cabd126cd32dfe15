"""Coarse-to-fine time grids (torch_ilqr.control.coarse_to_fine), on an ODE and on eq. (2.26)."""

import pytest
import torch

import torch_ilqr as ti
from tests.beyond_helpers import one_thread  # noqa: F401 (autouse)
from torch_ilqr.control.coarse_to_fine import coarse_to_fine, interpolate_controls


def test_zoh_repeats_and_linear_is_exact_on_affine_controls():
    U = torch.tensor([[1.0], [3.0], [-2.0]])
    assert interpolate_controls(U, 6, "zoh")[:, 0].tolist() == [1, 1, 3, 3, -2, -2]
    for mode in ("zoh", "linear"):
        assert torch.equal(interpolate_controls(U, 3, mode), U)
    t = (torch.arange(4.0) + 0.5) / 4  # coarse midpoints on [0, 1]
    coarse = torch.stack([2 * t - 1, 3 - t], dim=-1).expand(2, 4, 2)  # batched, m = 2
    tf = (torch.arange(12.0) + 0.5) / 12
    fine = interpolate_controls(coarse, 12, "linear")
    assert fine.shape == (2, 12, 2)
    inner = (tf >= t[0]) & (tf <= t[-1])  # outside the first/last midpoint it holds
    torch.testing.assert_close(fine[0, inner, 0], (2 * tf - 1)[inner], rtol=0, atol=1e-14)
    torch.testing.assert_close(fine[1, inner, 1], (3 - tf)[inner], rtol=0, atol=1e-14)
    assert float(fine[0, 0, 0]) == float(coarse[0, 0, 0])


@pytest.mark.parametrize("args,match", [
    ((torch.zeros(3), 4, "zoh"), "U must"), ((torch.zeros(3, 1), 0, "zoh"), "N must"),
    ((torch.zeros(3, 1), 4, "cubic"), "mode must")])
def test_interpolation_rejects_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        interpolate_controls(*args)


def _pendulum_solver(N: int) -> ti.ILQR:
    """Sec. 4.1 over T = 1 on N RK4 steps; the cost's R = ½ r dt scales with the grid."""
    return ti.problems.pendulum(dt=1.0 / N, horizon=N, method="rk4").solver(tol=1e-8)


def test_pendulum_coarse_grid_costs_as_many_iterations_and_the_fine_grid_fewer():
    """An ODE has A_k = I + O(dt): no cascade, so the coarse grid (N = 10) needs the same 6
    iterations as the fine one (N = 100); started from the coarse controls the fine grid needs 3,
    and the step sweeps (iterations × N) fall from 600 to 360, at the same optimum."""
    x0 = ti.problems.pendulum().x0
    zero = _pendulum_solver(100).solve(x0, torch.zeros(100, 1))
    assert int(zero.iterations) == 6
    out = coarse_to_fine(_pendulum_solver, x0, (10, 100), interpolation="zoh")
    assert out.iterations.tolist() == [6, 3] and int(out.work) == 360
    assert out.result.U.shape == (100, 1) and bool(out.result.converged)
    torch.testing.assert_close(out.result.cost, zero.cost, rtol=1e-9, atol=0)
    assert out.wall_time > 0 and out.horizons == (10, 100)


def _bilinear_solver(N: int) -> ti.ILQR:
    """Eq. (2.26) with the bilinear coupling x_kᵀ D u_k (the variant where iLQR's cascade
    happens): x⁺ = ½x² + u + xu, Q = 0, R = 0.1, Q_f = 1, x* = 2, Algorithm 1 (tol 1e-6)."""
    toy = ti.systems.QuadraticStateLinearControl(torch.tensor([[0.5]]), torch.tensor([[1.0]]),
                                                 D=torch.tensor([[1.0]]))
    cost = ti.QuadraticCost(torch.zeros(1, 1), 0.1 * torch.eye(1), torch.eye(1),
                            target=torch.tensor([2.0]))
    return ti.ILQR(toy, cost, tol=1e-6, max_iter=1000)


def test_bilinear_toy_iterations_are_not_the_cascade():
    """N = 5: 17 iterations from zero and as many from u = 0.01, where A_k = d u_k != 0 and
    there is no cascade: the count is slow convergence, not the N-step cascade.  N = 10: 343
    from zero; coarse N = 5, then N = 10: 17 + 96 iterations to the same cost."""
    x0 = torch.zeros(1)
    short = _bilinear_solver(5).solve(x0, torch.zeros(5, 1))
    const = _bilinear_solver(5).solve(x0, torch.full((5, 1), 0.01))
    assert int(short.iterations) == 17 and int(const.iterations) == 17
    zero = _bilinear_solver(10).solve(x0, torch.zeros(10, 1))
    assert int(zero.iterations) == 343
    out = coarse_to_fine(_bilinear_solver, x0, (5, 10), interpolation="zoh")
    assert out.iterations.tolist() == [17, 96]
    torch.testing.assert_close(out.result.cost, zero.cost, rtol=1e-4, atol=0)


def test_bilinear_toy_has_no_time_step_to_interpolate_on():
    """Repeating a coarse step's control over 4 fine steps of the same map is not one coarse
    step: from (5 -> 20) the initial fine rollout overflows and iLQR reports it as diverged."""
    out = coarse_to_fine(_bilinear_solver, torch.zeros(1), (5, 20), interpolation="zoh")
    assert out.result.statuses() == [ti.Status.DIVERGED]
    assert int(out.result.iterations) == 0 and not torch.isfinite(out.result.cost)


def test_a_callable_embedding_and_batched_starts():
    calls = []

    def embed(U, N):
        calls.append((U.shape, N))
        return interpolate_controls(U, N, "linear")

    x0 = ti.problems.pendulum().x0
    U0 = torch.zeros(3, 10, 1)
    out = coarse_to_fine(_pendulum_solver, x0, (10, 20), U0, interpolation=embed)
    assert calls == [((3, 10, 1), 20)]
    assert out.iterations.shape == (2, 3) and out.work.shape == (3,)


@pytest.mark.parametrize("kwargs,match", [
    ({"horizons": ()}, "non-empty"), ({"horizons": (20, 10)}, "strictly increasing"),
    ({"horizons": (10, 20), "interpolation": "cubic"}, "interpolation must"),
    ({"horizons": (10, 20), "U0": torch.zeros(20, 1)}, r"U0 must have shape \(10, m\)")])
def test_coarse_to_fine_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        coarse_to_fine(_pendulum_solver, torch.zeros(2), **kwargs)


def test_make_solver_must_return_an_ilqr():
    with pytest.raises(ValueError, match="must return an ILQR"):
        coarse_to_fine(lambda N: None, torch.zeros(2), (5,))
