"""time_parallel="auto" (the default), the grouped LineSearch options, ILQR.options() and the
one-thread switch of small solves.  The modes' agreement is tested against the sequential
solver (the reference: thesis Algorithm 1 plus the line search)."""

import json

import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.experiment.outputs import solver_options
from torch_ilqr.solvers import ilqr as ilqr_module
from torch_ilqr.solvers.ilqr import AUTO_MAX_BATCH, AUTO_MAX_STATES, LineSearch


def _pendulum(N=100):
    p = ti.problems.pendulum(horizon=N)
    return p.dynamics, p.cost, p.x0, p.zero_controls()


def test_thesis_configuration_stays_sequential_with_the_same_iterates():
    dyn, cost, x0, U0 = _pendulum()
    auto, seq = ti.ILQR(dyn, cost), ti.ILQR(dyn, cost, time_parallel=False)
    assert auto.mode == "sequential" and auto.options()["mode"] == "sequential"
    assert "line_search=False" in repr(auto)
    a, s = auto.solve(x0, U0), seq.solve(x0, U0)
    assert a.mode == s.mode == "sequential"
    assert torch.equal(a.U, s.U) and torch.equal(a.cost_history, s.cost_history)


def test_auto_runs_the_time_parallel_mode_to_the_sequential_optimum():
    """Both stop at |ΔJ| <= tol |J| = 1e-10 |J| near the same minimum; the time-parallel
    mode's own tests hold it to 1e-8 relative of the sequential cost, as here."""
    dyn, cost, x0, U0 = _pendulum()
    x0 = x0 + torch.tensor([[0.0, 0.0], [0.2, -0.1], [-0.3, 0.0]])
    U0 = U0.expand(3, -1, -1)
    auto = ti.ILQR(dyn, cost, tol=1e-10, line_search=True)
    assert auto.mode == "auto" and auto.options()["time_parallel"] == "auto"
    a = auto.solve(x0, U0)
    s = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, time_parallel=False).solve(x0, U0)
    assert a.mode == "time-parallel" and s.mode == "sequential"
    assert a.statuses() == s.statuses() == [ti.Status.CONVERGED] * 3
    torch.testing.assert_close(a.cost, s.cost, rtol=1e-8, atol=0)
    # the first iterate is the rollout of U0, as the sequential solver's
    torch.testing.assert_close(a.cost_history[0], s.cost_history[0], rtol=1e-14, atol=0)


def test_choose_mode_follows_the_documented_rule():
    dyn, cost, _, _ = _pendulum()
    s = ti.ILQR(dyn, cost, line_search=True)
    assert s.choose_mode(1, "cpu") == "time-parallel"
    assert s.choose_mode(AUTO_MAX_BATCH, "cpu") == "time-parallel"
    assert s.choose_mode(AUTO_MAX_BATCH + 1, "cpu") == "sequential"
    assert s.choose_mode(1, "cuda") == "sequential"  # not measured there: sequential
    assert s.choose_mode(1, "cpu", grad=True) == "sequential"
    assert s.choose_mode(AUTO_MAX_BATCH + 1, "cuda", states=True) == "time-parallel"
    forced = ti.ILQR(dyn, cost, line_search=True, time_parallel=True)
    assert forced.choose_mode(10**6, "cuda", grad=True) == "time-parallel"
    off = ti.ILQR(dyn, cost, line_search=True, time_parallel=False)
    assert off.choose_mode(1, "cpu") == "sequential" and off.mode == "sequential"


@pytest.mark.parametrize("options,reason", [
    ({}, "line_search=False"),
    ({"line_search": True, "u_lower": -1.0, "u_upper": 1.0}, "control bounds"),
    ({"line_search": True, "backward": "torch"}, "backward='torch'"),
])
def test_auto_is_sequential_where_the_rule_says_so(options, reason):
    dyn, cost, x0, U0 = _pendulum(N=20)
    solver = ti.ILQR(dyn, cost, **options)
    assert solver.mode == "sequential" and reason in repr(solver)
    assert solver.solve(x0, U0).mode == "sequential"
    with pytest.raises(ValueError, match="X0.*" + reason.split("=")[0]):
        solver.solve(x0, U0, X0=torch.zeros(21, 2))


def test_auto_is_sequential_for_general_costs_and_large_states():
    dyn, cost, _, _ = _pendulum(N=20)
    general = ti.ILQR(dyn, ti.AutodiffCost.from_quadratic(cost), line_search=True)
    assert general.mode == "sequential" and "QuadraticCost" in repr(general)
    n = AUTO_MAX_STATES + 1
    big = ti.problems.burgers(n=n, horizon=5)
    wide = ti.ILQR(big.dynamics, big.cost, line_search=True)
    assert wide.mode == "sequential" and f"n = {n}" in repr(wide)


def test_a_large_batch_runs_sequentially_and_x0_states_pick_the_time_parallel_mode():
    dyn, cost, x0, U0 = _pendulum(N=5)
    solver = ti.ILQR(dyn, cost, line_search=True, max_iter=2)
    B = AUTO_MAX_BATCH + 1
    assert solver.solve(x0.expand(B, 2), U0.expand(B, -1, -1)).mode == "sequential"
    X0 = dyn.rollout(x0[None], U0[None])[0]
    assert solver.solve(x0, U0, X0=X0).mode == "time-parallel"


def test_line_search_options_group_the_keywords():
    dyn, cost, x0, U0 = _pendulum(N=30)
    grouped = ti.ILQR(dyn, cost, tol=1e-9, line_search=LineSearch(
        alphas=[1.0, 0.25], regularization=1e-3, reg_factor=4.0), time_parallel=False)
    keywords = ti.ILQR(dyn, cost, tol=1e-9, line_search=True, alphas=(1.0, 0.25),
                       regularization=1e-3, reg_factor=4.0, time_parallel=False)
    assert grouped.options() == keywords.options()
    assert grouped.line_search and grouped.alphas == (1.0, 0.25) and grouped.reg_factor == 4.0
    a, b = grouped.solve(x0, U0), keywords.solve(x0, U0)
    assert torch.equal(a.U, b.U) and torch.equal(a.iterations, b.iterations)
    with pytest.raises(ValueError, match=r"\['armijo'\]"):
        ti.ILQR(dyn, cost, line_search=LineSearch(), armijo=0.5)
    with pytest.raises(ValueError, match="alphas"):
        LineSearch(alphas=(1.0, 2.0))
    with pytest.raises(ValueError, match="regularization"):
        LineSearch(regularization=-1.0)
    with pytest.raises(ValueError, match="step_control"):
        LineSearch(step_control="wild")


def test_options_name_every_answer_changing_option():
    dyn, cost, _, _ = _pendulum(N=10)
    opts = ti.ILQR(dyn, cost).options()
    assert set(opts) == {"tol", "max_iter", "line_search", "alphas", "armijo",
                         "regularization", "reg_factor", "reg_min", "reg_max", "step_control",
                         "time_parallel", "mode", "bounds", "backward", "memory_budget"}
    searched = solver_options(ti.ILQR(dyn, cost, line_search=True))
    for option in ({"step_control": "proximal"}, {"reg_max": 1e3}, {"time_parallel": False},
                   {"time_parallel": True}):
        changed = solver_options(ti.ILQR(dyn, cost, line_search=True, **option))
        assert changed != searched, option
    # Algorithm 1 is sequential under "auto" too: the same answers, the same options
    assert solver_options(ti.ILQR(dyn, cost, time_parallel=False))["mode"] == solver_options(
        ti.ILQR(dyn, cost))["mode"] == "sequential"
    json.dumps(solver_options(ti.ILQR(dyn, cost, u_lower=-1.0, u_upper=1.0)))


class _Threads:
    def __init__(self):
        self.seen = []

    def on_iteration(self, it, J, info):
        self.seen.append(torch.get_num_threads())

    def on_finish(self, result):
        pass


@pytest.mark.parametrize("limit,inside", [(2**20, 1), (0, 2)])
def test_small_solves_run_on_one_thread_and_restore_the_count(monkeypatch, limit, inside):
    monkeypatch.setattr(ilqr_module, "ONE_THREAD_MAX_WORK", limit)
    dyn, cost, x0, U0 = _pendulum(N=10)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        log = _Threads()
        ti.ILQR(dyn, cost, max_iter=2, logger=log).solve(x0, U0)
        assert set(log.seen) == {inside} and torch.get_num_threads() == 2
        with pytest.raises(ValueError, match="U0"):  # restored after an error too
            ti.ILQR(dyn, cost).solve(x0, torch.zeros(10, 3))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
