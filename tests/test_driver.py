"""The iteration driver shared by both solver modes (``torch_ilqr.solvers.iterations``),
tested with a toy mode whose iterates are known in closed form, and its Levenberg–Marquardt
schedule against the rule written out."""

import math

import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.solvers.ilqr import LineSearch
from torch_ilqr.solvers.iterations import Members, iterate, levenberg_marquardt

F64 = torch.float64


class _Halving:
    """A toy mode: J halves every step; member b converges after stops[b] steps (never where
    stops[b] < 0).  Records which members each step saw (by their index column X[:, 0, 0])."""

    name = "toy"

    def __init__(self, stops):
        self.stops = torch.tensor(stops)
        self.seen = []

    def start(self, members, x0, U, X0=None):
        B, N, _ = U.shape
        X = x0[:, None, :].expand(B, N + 1, x0.shape[1]).clone()
        J = x0[:, 0].abs() + 1.0
        return {"X": X, "U": U.clone(), "J": J, "count": torch.zeros(B, dtype=F64)}, \
            torch.isfinite(x0).all(-1)

    def step(self, members, state):
        who = state["X"][:, 0, 1].long()
        self.seen.append(who.tolist())
        count = state["count"] + 1
        status = torch.where(count.long() == self.stops[who], 0, -1)  # CONVERGED / RUNNING
        new = dict(state, J=state["J"] / 2, count=count, mu=state["mu"] + 1)
        new["G"] = state["G"] + 1
        return new, status


class _Log:
    def __init__(self):
        self.active, self.finished = [], None

    def on_iteration(self, it, J, info):
        self.active.append(info["active"])

    def on_finish(self, result):
        self.finished = result


class _Select:
    """Dynamics and cost stand-ins: ``select`` records nothing, returns itself."""

    def select(self, idx):
        return self


def test_driver_stops_members_alone_and_keeps_their_history():
    stops = [1, 3, -1, 2]
    B, N = 4, 3
    x0 = torch.stack([torch.zeros(B, dtype=F64), torch.arange(B, dtype=F64)], dim=1)
    x0[2, 0] = 7.0  # J0 = 8 for member 2
    mode, log = _Halving(stops), _Log()
    res = iterate(mode, Members(_Select(), _Select()), x0, torch.zeros(B, N, 1, dtype=F64),
                  max_iter=5, regularization=0.25, logger=log)
    # members still running each step: all, then without 0, then without 3, then 1 is done
    assert mode.seen == [[0, 1, 2, 3], [1, 2, 3], [1, 2], [2], [2]]
    assert res.iterations.tolist() == [1, 3, 5, 2]
    assert [s.name for s in res.statuses()] == ["CONVERGED", "CONVERGED", "MAX_ITER",
                                                "CONVERGED"]
    J0 = torch.tensor([1.0, 1.0, 8.0, 1.0], dtype=F64)
    expected = torch.stack([J0 / 2 ** torch.minimum(torch.tensor(stops[:2] + [5, 2]),
                                                    torch.tensor(i)) for i in range(6)])
    assert torch.equal(res.cost_history, expected)
    assert torch.equal(res.cost, expected[-1])
    assert torch.equal(res.k, torch.tensor([1.0, 3, 5, 2], dtype=F64)[:, None, None].expand(
        B, N, 1))  # G written back only for the members that stepped
    assert log.active == [4, 4, 3, 2, 1, 1] and log.finished is res and res.mode == "toy"


def test_driver_marks_a_non_finite_start_diverged_without_a_step():
    x0 = torch.tensor([[0.0, 0.0], [math.nan, 1.0]], dtype=F64)
    mode = _Halving([1, 1])
    res = iterate(mode, Members(_Select(), _Select()), x0, torch.zeros(2, 2, 1, dtype=F64),
                  max_iter=3, regularization=0.0)
    assert [s.name for s in res.statuses()] == ["CONVERGED", "DIVERGED"]
    assert res.iterations.tolist() == [1, 0] and mode.seen == [[0]]


def test_levenberg_marquardt_schedule_as_written():
    """× reg_factor (at least reg_min) after a failure, ÷ reg_factor after a success (0
    below reg_min); flagged above reg_max after a failure."""
    s = LineSearch(reg_factor=10.0, reg_min=1e-6, reg_max=1e3)
    mu = torch.tensor([0.0, 1.0, 1e-6, 500.0, 500.0], dtype=F64)
    failed = torch.tensor([True, False, False, True, False])
    new, over = levenberg_marquardt(mu, failed, s)
    assert new.tolist() == [1e-6, 0.1, 0.0, 5000.0, 50.0]
    assert over.tolist() == [False, False, False, True, False]


@pytest.mark.parametrize("time_parallel", [False, True])
def test_both_modes_run_through_the_driver(time_parallel):
    """The modes report themselves; the driver's bookkeeping gives one row of history per
    iteration of the longest-running member."""
    p = ti.problems.pendulum()
    x0 = p.x0 + torch.tensor([[0.0, 0.0], [0.2, 0.0]])
    res = ti.ILQR(p.dynamics, p.cost, tol=1e-8, line_search=True,
                  time_parallel=time_parallel).solve(x0, p.zero_controls().expand(2, -1, -1))
    assert res.mode == ("time-parallel" if time_parallel else "sequential")
    assert bool(res.converged.all())
    assert res.cost_history.shape[0] == int(res.iterations.max()) + 1
