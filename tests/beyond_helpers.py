"""Small problems shared by the rollout, MPC and coarse-to-fine tests."""

from __future__ import annotations

import functools
import math

import pytest
import torch

import torch_ilqr as ti
from tests.conftest import linear_dynamics, random_controllable


@pytest.fixture(autouse=True)
def one_thread():
    """These problems are tiny: one intra-op thread is faster, and on a busy machine far faster.
    Imported into a test module, it applies to each of its tests."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def lq_problem(n: int = 3, m: int = 2, seed: int = 0):
    """x_{k+1} = A x + B u, J = Σ xᵀQx + uᵀRu + x_NᵀQ_f x_N: (dynamics, cost, x0)."""
    A, B = random_controllable(n, m, seed)
    g = torch.Generator().manual_seed(seed)
    L = torch.randn(n, n, generator=g, dtype=torch.float64)
    cost = ti.QuadraticCost(L @ L.T / n + 0.1 * torch.eye(n, dtype=torch.float64),
                            0.5 * torch.eye(m, dtype=torch.float64),
                            2.0 * torch.eye(n, dtype=torch.float64))
    return linear_dynamics(A, B), cost, torch.randn(n, generator=g, dtype=torch.float64)


@functools.cache
def tiny_burgers(order: int = 3, n: int = 24, dt: float = 0.05, horizon: int = 40):
    """A 24-state Burgers FOM over T = 2 and its BT ROM: (fom Problem, rom Problem)."""
    fom = ti.problems.burgers(n=n, dt=dt, horizon=horizon)
    A, B, C = (M.numpy() for M in (fom.system.A, fom.system.B, fom.system.C))
    return fom, ti.problems.reduce(fom, ti.reduction.balanced_truncation(A, B, C, order))


@functools.cache
def tiny_burgers_solution(order: int = 3):
    """(fom, rom, iLQR result on the ROM from zero controls, tol 1e-9)."""
    fom, rom = tiny_burgers(order)
    res = ti.ILQR(rom.dynamics, rom.cost, tol=1e-9).solve(rom.x0, rom.zero_controls())
    return fom, rom, res


def smooth_perturbations(nodes: torch.Tensor, count: int, scale: float, seed: int = 0):
    """(count, n) random fields Σ_{k<=3} a_k sin(2πkξ) + b_k cos(2πkξ), a, b ~ N(0, scale²/9)."""
    g = torch.Generator().manual_seed(seed)
    k = torch.arange(1, 4, dtype=nodes.dtype)[:, None]
    a = scale / 3 * torch.randn(count, 2, 3, 1, generator=g, dtype=nodes.dtype)
    phase = 2 * math.pi * k * nodes
    return (a[:, 0] * torch.sin(phase) + a[:, 1] * torch.cos(phase)).sum(1)
