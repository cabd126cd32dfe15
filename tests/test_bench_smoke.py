"""Seconds-long smoke tests of the benchmark scripts (torch_ilqr only, in-process)."""

import math

import numpy as np
import pytest
import torch

from benchmarks import bench_solvers, problems, rescore
from benchmarks.solvers import SOLVERS, torch_ilqr_solver


def test_quick_benchmark_table(tmp_path, capsys):
    out = tmp_path / "table.md"
    rows = bench_solvers.main(["--quick", "--in-process", "--repeats", "1",
                               "--solvers", "torch_ilqr", "torch_ilqr_thesis",
                               "torch_ilqr_parallel", "torch_ilqr_torch_backward",
                               "--problems", "pendulum", "burgers5", "--markdown", str(out)])
    assert len(rows) == 16  # 2 problems x batches (1, 4) x 4 solvers
    for r in rows:
        assert math.isfinite(float(r["J"].mean())) and r["gap"] < 1e-8, r
        assert "MODEL MISMATCH" not in r["notes"]
    text = out.read_text()
    assert "| pendulum | 4 | torch_ilqr |" in text and "Solver settings:" in text
    assert text in capsys.readouterr().out


def test_missing_peer_is_a_row_not_a_crash(monkeypatch):
    monkeypatch.setitem(SOLVERS, "absent", ("benchmarks.solvers.no_such_peer", {}))
    args = bench_solvers.parse_args(["--quick", "--in-process", "--solvers", "torch_ilqr"])
    args.solvers = ["absent"]
    args.problems = ["pendulum"]
    rows = bench_solvers.run_all(args, bench_solvers.Runner(args, "unused"))
    assert rows and all(r["notes"].startswith("not installed") for r in rows)
    assert "J" not in rows[0]


@pytest.mark.parametrize("name", ["pendulum", "burgers5"])
def test_rescore_matches_torch_ilqr_cost(name):
    """The shared NumPy rollout and torch_ilqr's model agree on a random control sequence."""
    p = problems.get(name, quick_run=True)
    x0 = p.initial_states(3)
    U = 0.1 * np.random.default_rng(0).standard_normal((3, p.horizon, p.control_dim))
    dyn, cost = torch_ilqr_solver.build(p)
    X = dyn.rollout(torch.from_numpy(x0), torch.from_numpy(U))
    ours = cost.evaluate(X, torch.from_numpy(U)).numpy()
    np.testing.assert_allclose(rescore.rescore(p, x0, U), ours, rtol=1e-12)


def test_general_costs_objectives_match_the_library_rollout():
    """L-BFGS-B's independent objectives (NumPy rollouts, adjoint gradients) against the
    library's rollout and cost differentiated by autograd, at random controls: J and ∇J to
    1e-12 relative (both are float64 evaluations of the same sums; measured 4e-16)."""
    from benchmarks import bench_general_costs as bgc

    torch.set_default_dtype(torch.float64)
    rng = np.random.default_rng(0)
    for build in bgc.PROBLEMS:
        problem = build(N=12)
        z = 0.5 * rng.standard_normal(problem.horizon * problem.control_dim)
        J, g = bgc.independent_objective(problem)(z)
        J_ref, g_ref = bgc.shooting_objective(problem)(z)
        assert abs(J - J_ref) <= 1e-12 * abs(J_ref), problem.name
        np.testing.assert_allclose(g, g_ref, rtol=0, atol=1e-12 * np.abs(g_ref).max())


def test_general_costs_quick_table(capsys):
    """bench_general_costs --quick on the barrier problem: both solvers reach the same optimum
    (relative gap 1e-8: L-BFGS-B's ftol = 1e-15 absolute on J ~ 1e-3, plus margin), and
    L-BFGS-B's exact J is finite (its iterate stayed inside the barrier)."""
    from benchmarks import bench_general_costs as bgc

    rows = bgc.main(["--quick", "--problems", "pendulum_barrier"])
    assert [r["status"] for r in rows] == ["CONVERGED"]
    for r in rows:
        assert math.isfinite(r["lbfgsb_J"]) and abs(r["gap"]) < 1e-8, r
    assert "| pendulum, log-barrier |v| < 4 (N=30) | 24 |" in capsys.readouterr().out


def test_bench_bounds_side_by_side(capsys):
    """bench_bounds --side-by-side at batches 1 and 4: the bounded solve by the compiled and by
    the torch sweep give the same iterations (and, by the table, J and U to rounding)."""
    from benchmarks import bench_bounds

    bench_bounds.main(["--side-by-side", "--batch", "4", "--repeats", "1"])
    out = capsys.readouterr().out
    assert out.count("same iterations True") == 2
    assert "| 4 | bounded (auto) |" in out and "| 1 | unbounded |" in out
