"""The learn_burgers app: viscosity and control weight recovered through the solver."""

import json

import pytest

from tests.experiment.helpers import read_scalars, run_app, run_in_process


@pytest.mark.app
def test_learn_burgers_recovers_parameters(tmp_path):
    res = run_in_process("learn_burgers", tmp_path, "system.n=21", "system.horizon=40",
                         "learn.members=2", "learn.steps=12")
    assert res["relative_error"]["viscosity"] < 1e-3
    assert res["relative_error"]["input_weight"] < 1e-3
    loss = res["history"]["loss"]
    assert loss[-1] < 1e-6 * loss[0]
    assert (tmp_path / "learning_curve.png").exists()
    assert len(read_scalars(tmp_path / "tb", "learn/viscosity_error")) == 12


@pytest.mark.app
def test_learn_burgers_script_runs(tmp_path):
    run_app("learn_burgers", f"hydra.run.dir={tmp_path}", "system.n=11", "system.horizon=20",
            "learn.members=1", "learn.steps=2", "logger=none")
    assert "learned" in json.loads((tmp_path / "results.json").read_text())
