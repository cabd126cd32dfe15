"""Smoke test of benchmarks/gpu_check.py (the CUDA check) on the CPU, so that it cannot rot."""

import pytest
import torch

from benchmarks import gpu_check


def test_quick_table_on_the_cpu(capsys):
    assert gpu_check.main(["--device", "cpu", "--quick"]) == 0
    out = capsys.readouterr().out
    for name in ("pendulum sequential", "pendulum time-parallel", "implicit gradients",
                 "Burgers BT ROMs"):
        assert name in out
    assert "| NO |" not in out


def test_a_difference_beyond_its_bound_fails_the_row():
    calls = []

    def run(device):  # the second solve (the "device") is off by 10x the cost bound
        calls.append(device)
        cost = 1.0 + (10 * gpu_check.COST_BOUND if len(calls) > 1 else 0.0)
        return {"cost": torch.tensor([cost]), "U": torch.ones(1, 3, 1)}, 1

    row = gpu_check.measure(gpu_check.Case("shifted", 1, run), "cpu")
    assert not row["ok"] and row["diffs"]["cost"] == pytest.approx(10 * gpu_check.COST_BOUND)
    assert row["diffs"]["U"] == 0.0


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA available")
def test_without_cuda_it_says_so(capsys):
    assert gpu_check.main([]) == 2
    assert "CUDA not available" in capsys.readouterr().err
