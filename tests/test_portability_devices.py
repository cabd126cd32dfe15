"""Coarse-to-fine results follow the inputs' device and dtype (no CPU tensor is made for
inputs elsewhere: checked on the ``meta`` device, which has no data, and with float32)."""

import math
from types import SimpleNamespace

import torch

import torch_ilqr as ti
from torch_ilqr.control.coarse_to_fine import CoarseToFineResult, interpolate_controls


def test_work_is_computed_on_the_iterations_device():
    for shape in ((), (3,)):
        levels = tuple(SimpleNamespace(iterations=torch.zeros(shape, dtype=torch.long,
                                                              device="meta")) for _ in range(2))
        work = CoarseToFineResult(levels, (4, 8)).work
        assert work.device.type == "meta" and work.shape == shape


def test_work_counts_iterations_times_steps():
    levels = tuple(SimpleNamespace(iterations=torch.tensor([i, 2 * i])) for i in (1, 3))
    assert CoarseToFineResult(levels, (4, 8)).work.tolist() == [1 * 4 + 3 * 8, 2 * 4 + 6 * 8]


def test_interpolation_stays_on_the_controls_device_and_dtype():
    for mode in ("zoh", "linear"):
        U = torch.empty(2, 5, 1, dtype=torch.float32, device="meta")
        out = interpolate_controls(U, 12, mode)
        assert out.device.type == "meta" and out.dtype == torch.float32
        assert out.shape == (2, 12, 1)


def test_float32_inputs_give_float32_levels():
    dtype = torch.float32

    def make_solver(N):
        dt = 1.0 / N
        dyn = ti.discretize(ti.systems.InvertedPendulum(), dt, "rk4")
        eye = torch.eye(2, dtype=dtype)
        cost = ti.QuadraticCost(0 * eye, 1e-2 * dt * eye[:1, :1], eye)
        return ti.ILQR(dyn, cost, tol=1e-4, line_search=True, max_iter=50)

    x0 = torch.tensor([math.pi / 4, 0.0], dtype=dtype)
    res = ti.coarse_to_fine(make_solver, x0, (10, 20), U0=torch.zeros(10, 1, dtype=torch.float64))
    for level in res.levels:
        assert level.X.dtype == level.U.dtype == level.cost.dtype == dtype
    assert res.work.device == x0.device and int(res.work) > 0
