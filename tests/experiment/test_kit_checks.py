"""The experiment kit refuses what it cannot trust: a bad config value in one line naming its
key, a FOM-baseline cache keyed on every solver option and on the library's code, and a
Fig. 4.4 that draws no line through ROM orders that blew up."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

import torch_ilqr as ti
from tests.experiment.helpers import run_app
from torch_ilqr import plotting
from torch_ilqr.experiment.builders import ConfigError, build_problem
from torch_ilqr.experiment.outputs import cached, library_fingerprint, solver_options


def test_a_bad_system_value_is_a_config_error_naming_its_key():
    from omegaconf import OmegaConf

    with pytest.raises(ConfigError, match=r"^system\.n must be an integer >= 3, got -3"):
        build_problem(OmegaConf.create({"name": "burgers", "n": -3}), torch.float64)
    with pytest.raises(ConfigError, match=r"^system\.name must be one of"):
        build_problem(OmegaConf.create({"name": "burger"}), torch.float64)


@pytest.mark.app
def test_a_bad_config_value_exits_in_one_line_without_a_traceback(tmp_path):
    proc = run_app("burgers_closed_loop", f"hydra.run.dir={tmp_path}", "system.n=-3",
                   check=False)
    assert proc.returncode != 0
    assert "invalid config: system.n must be an integer >= 3, got -3" in proc.stderr
    assert "Traceback" not in proc.stderr
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["status"] == "failed" and "system.n" in res["error"]


def _pendulum_solver(**options):
    problem = ti.problems.pendulum()
    return ti.ILQR(problem.dynamics, problem.cost, **options)


@pytest.mark.parametrize("option", [{"backward": "torch"}, {"time_parallel": True},
                                    {"alphas": (1.0, 0.5)}, {"line_search": True},
                                    {"u_lower": -1.0, "u_upper": 1.0}])
def test_solver_options_tell_every_answer_changing_option_apart(option):
    base = solver_options(_pendulum_solver())
    changed = solver_options(_pendulum_solver(**option))
    assert base != changed
    json.dumps(changed)  # a cache key must be JSON


def test_library_fingerprint_holds_the_version_and_a_source_digest():
    print_ = library_fingerprint()
    assert print_["version"] == ti.__version__ and len(print_["sources"]) == 20


def test_cache_recomputes_when_the_key_changes(tmp_path):
    calls = []

    def compute():
        calls.append(1)
        return (torch.ones(2), {"cost": 1.0})

    key = {"solver": solver_options(_pendulum_solver()), "library": library_fingerprint()}
    cached(str(tmp_path), "x", key, compute)
    cached(str(tmp_path), "x", key, compute)
    assert len(calls) == 1
    other = dict(key, solver=solver_options(_pendulum_solver(backward="torch")))
    cached(str(tmp_path), "x", other, compute)
    assert len(calls) == 2


def test_fig4_4_breaks_its_line_at_blown_up_orders_and_marks_them_inside_the_axes():
    errors = {"BT": {1: 0.5, 3: 0.1, 5: math.inf, 7: 0.01}, "LQG-BT": {1: math.inf, 3: math.inf}}
    fig = plotting.plot_errors_by_order(errors, title="Fig. 4.4")
    ax = fig.axes[0]
    bt_line = next(line for line in ax.lines if line.get_label() == "BT")
    x, y = bt_line.get_xdata(), np.asarray(bt_line.get_ydata(), dtype=float)
    assert list(x) == [1, 3, 5, 7] and np.isnan(y[2]) and np.isfinite(y[[0, 1, 3]]).all()
    marks = [line for line in ax.lines if "blew up" in line.get_label()]
    assert {m.get_label() for m in marks} == {"BT: ROM blew up", "LQG-BT: ROM blew up"}
    for mark in marks:  # axes-fraction heights strictly inside the frame: clear of the title
        assert all(0 < h < 1 for h in mark.get_ydata())
    assert ax.get_yscale() == "log"
    fig.clf()
