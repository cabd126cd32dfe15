"""Seconds-long smoke test of benchmarks/bench_solvers.py (torch_ilqr only, in-process)."""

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
