"""Solver features that do not combine yet fail loudly instead of silently dropping one."""


import pytest
import torch

import torch_ilqr as ti


@pytest.fixture
def pendulum():
    dyn = ti.discretize(ti.systems.InvertedPendulum(), dt=0.01, method="euler")
    cost = ti.QuadraticCost(Q=torch.zeros(2, 2, dtype=torch.float64),
                            R=5e-8 * torch.eye(1, dtype=torch.float64),
                            Qf=0.5 * torch.eye(2, dtype=torch.float64))
    return dyn, cost


def test_time_parallel_rejects_autodiff_costs(pendulum):
    dyn, cost = pendulum
    ti.ILQR(dyn, cost, time_parallel=True, u_lower=-5.0, u_upper=5.0)  # bounds are supported
    with pytest.raises(ValueError, match="time_parallel=True.*AutodiffCost"):
        ti.ILQR(dyn, ti.AutodiffCost.from_quadratic(cost), time_parallel=True)
