"""The scaling study: its config, its fits on synthetic data, and a seconds-long
multirun sweep read back through results.json, the report and TensorBoard."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from tests.experiment.helpers import REPO, compose_app, read_scalars, run_app
from torch_ilqr.experiment.scaling import app as scaling
from torch_ilqr.experiment.scaling import fitting, report, runner
from torch_ilqr.experiment.scaling.measure import IterationClock, batch_initial_states

PRESETS = ["scaling_n", "scaling_n_rom", "scaling_N", "scaling_batch", "scaling_quick"]


def compose_scaling(overrides=()):
    return compose_app("scaling", overrides)


@pytest.mark.parametrize("preset", PRESETS)
def test_presets_compose(preset):
    cfg = compose_scaling([f"experiment={preset}"])
    assert cfg.scaling.time_limit_s > 0 and cfg.system.name == "burgers"


def test_default_point_is_the_thesis_setup():
    cfg = compose_scaling()
    assert (cfg.system.n, cfg.system.horizon, cfg.rom.order, cfg.threads) == (101, 500, 5, 1)
    assert scaling.check(cfg) == ["fom", "bt", "lqgbt"]
    assert scaling.point_config(cfg).system.dt == pytest.approx(0.01)
    assert scaling.point_config(compose_scaling(["system.horizon=1000"])).system.dt == 0.005


def test_other_apps_have_no_scaling_node():
    cfg = compose_app("burgers_closed_loop")
    assert "scaling" not in cfg and "feedback" not in cfg and "mpc" not in cfg


@pytest.mark.parametrize("override", ["scaling.foo=1", "scaling.batch=many"])
def test_schema_rejects_unknown_keys_and_wrong_types(override):
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException):
        compose_scaling([override])


@pytest.mark.parametrize("overrides,match", [
    (["scaling.batch=0"], "scaling.batch"), (["scaling.time_limit_s=0"], "time_limit_s"),
    (["scaling.fom=false", "rom=none"], "nothing to measure"),
    (["rom.order=200"], "rom.order"), (["scaling.batch_spread=-1"], "batch_spread")])
def test_check_rejects_bad_options(overrides, match):
    with pytest.raises(ValueError, match=match):
        scaling.check(compose_scaling(overrides))


def test_check_needs_the_scaling_node():
    cfg = OmegaConf.create({"scaling": None})
    with pytest.raises(ValueError, match="conf/scaling.yaml"):
        scaling.check(cfg)


# -- fits ---------------------------------------------------------------------------------
def test_power_law_fit_recovers_a_known_exponent():
    x = np.array([51.0, 101, 201, 401, 801])
    exact = fitting.power_law_fit(x, 3e-6 * x**2.4)
    assert exact.exponent == pytest.approx(2.4) and exact.prefactor == pytest.approx(3e-6)
    assert exact.r2 == pytest.approx(1.0) and exact.exponent_se == pytest.approx(0, abs=1e-9)
    rng = np.random.default_rng(0)
    t = 3e-6 * x**2.4 * np.exp(0.1 * rng.standard_normal(x.size))
    noisy = fitting.power_law_fit(x, t)
    assert abs(noisy.exponent - 2.4) < 3 * noisy.exponent_se and 0.9 < noisy.r2 < 1
    assert noisy.solve_for(float(noisy(400.0))) == pytest.approx(400.0)
    two = fitting.power_law_fit([10, 20], [1, 8])
    assert two.exponent == pytest.approx(3) and two.exponent_se is None and two.cov is None


@pytest.mark.parametrize("x,t", [([1, 2], [1, -1]), ([1, 1], [1, 2]), ([1, 2, 3], [1, 2])])
def test_power_law_fit_rejects_bad_data(x, t):
    with pytest.raises(ValueError):
        fitting.power_law_fit(x, t)


def test_crossing_of_two_fits():
    x = np.array([5.0, 10, 20, 40, 80])
    rng = np.random.default_rng(1)
    a = fitting.power_law_fit(x, 0.01 * x**3 * np.exp(0.05 * rng.standard_normal(5)))
    b = fitting.power_law_fit(x, 1.0 * x * np.exp(0.05 * rng.standard_normal(5)))
    c = fitting.crossing(a, b)  # 0.01 x^3 = x at x = 10
    assert c["x"] == pytest.approx(10, rel=0.2) and c["interval"][0] < c["x"] < c["interval"][1]
    assert c["inside"]
    assert fitting.crossing(a, a) is None


def test_bracketed_crossings_interpolate_in_log_log():
    x = [10, 100, 1000]
    assert fitting.bracketed_crossings(x, [1, 100, 10000], [10, 10, 10]) == [pytest.approx(
        math.sqrt(1000), rel=1e-9)]
    assert fitting.bracketed_crossings(x, [1, 2, 3], [10, 10, 10]) == []


def test_aggregate_keeps_converged_and_stopped_runs_apart():
    done = {"status": "ok", "complete": True, "path_s": 400.0, "per_iteration_s": 16.0,
            "cost": 2.0, "wall_s": 410.0}
    stopped = {"status": "timeout", "complete": False, "path_s": None, "per_iteration_s": 28.0,
               "cost": None, "wall_s": 601.0, "iterations_done": 20}
    agg = report.aggregate([done, stopped])
    assert agg["complete"] and agg["complete_runs"] == 1 and agg["runs"] == 2
    assert agg["path_s"] == 400.0 and agg["per_iteration_s"] == 22.0 and agg["cost"] == 2.0
    assert agg["stopped"] == [{"status": "timeout", "wall_s": 601.0, "cpu_s": None,
                               "iterations_done": 20}]
    assert "1 of 2 runs" in report._pair(agg, "path", complete=True)
    assert report._pair(report.aggregate([stopped]), "path", complete=True).startswith("> 601")


def test_iteration_clock_and_batch_states():
    clock = IterationClock()
    for it in range(3):
        clock.on_iteration(it, torch.tensor([5.0 - it, 9.0]), {"active": 2 - it})
    assert len(clock.iteration_s) == 2 and clock.initial_s >= 0
    assert clock.costs == [5.0, 4.0, 3.0] and clock.active == [2, 1, 0]
    x0 = torch.arange(1.0, 4.0)
    X0 = batch_initial_states(x0, 5, 0.2, seed=0)
    assert X0.shape == (5, 3) and torch.equal(X0[0], x0)
    ratio = X0[:, 0] / x0[0]
    assert bool(((ratio >= 0.8) & (ratio <= 1.2)).all())


# -- the app --------------------------------------------------------------------------------
@pytest.mark.app
def test_tiny_sweep_results_report_and_tensorboard(tmp_path):
    sweep = tmp_path / "sweep"
    run_app("scaling", f"hydra.sweep.dir={sweep}", "experiment=scaling_quick", "rom=bt",
            "system.n=12,16", multirun=True)
    jobs = sorted(sweep.glob("*/results.json"))
    assert len(jobs) == 2
    for path in jobs:
        res = json.loads(path.read_text())
        assert res["point"]["N"] == 20 and res["point"]["n"] in (12, 16)
        assert res["environment"]["threads"] == 1 and len(res["environment"]["load_average"]) == 3
        assert set(res["paths"]) == {"fom", "bt"}
        for rec in res["paths"].values():
            assert rec["status"] == "ok" and rec["complete"], rec.get("error")
            assert rec["per_iteration_s"] > 0 and rec["path_s"] > 0 and rec["peak_rss_gb"] > 0.05
            assert rec["per_iteration_cpu_s"] > 0 and rec["cpu_s"] > 0
            assert len(rec["iteration_s"]) == rec["iterations"] >= 1
            assert rec["fom_cost"] > 0
        bt = res["paths"]["bt"]
        assert bt["setup_s"] > 0 and 0 < bt["rom_cost"] and bt["fom_eval_members"] == 1
        for kind, rec in res["paths"].items():
            assert len(read_scalars(path.parent / "tb", f"{kind}/iteration_s")) == rec[
                "iterations"]
            assert read_scalars(path.parent / "tb", f"{kind}/cost") == pytest.approx(
                rec["cost_trace"][1:], rel=1e-6)
        assert (path.parent / "time_to_cost.png").exists()
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / "scaling_report.py"),
                           str(sweep), "--n-ref", "12", "--N-ref", "20"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    md = (sweep / "scaling.md").read_text()
    assert "Fitted exponents" in md and "| 16 |" in md and "Break-even" in md
    assert (sweep / "scaling_n.png").exists()
    fits = json.loads((sweep / "scaling_fits.json").read_text())
    assert {"wall", "cpu"} <= set(fits["n"]["fits"])
    assert "fom_per_iteration" in fits["n"]["fits"]["wall"]
    assert len(read_scalars(sweep / "tb", "scaling_n/fom_per_iteration")) == 2
    summary = subprocess.run([sys.executable, str(REPO / "experiments" / "summarize.py"),
                              str(sweep), "--x", "system.n", "--group", "rom.method",
                              "--y", "paths.fom.per_iteration_s"],
                             capture_output=True, text=True, timeout=120)
    assert summary.returncode == 0, summary.stderr
    assert "| bt | 12 |" in (sweep / "summary.md").read_text()


@pytest.mark.app
def test_a_path_over_its_time_limit_is_recorded_not_fatal(tmp_path):
    run_app("scaling", f"hydra.run.dir={tmp_path}", "experiment=scaling_quick", "rom=none",
            "scaling.time_limit_s=0.5", "logger=none")
    rec = json.loads((tmp_path / "results.json").read_text())["paths"]["fom"]
    assert rec["status"] == "timeout" and not rec["complete"] and rec["wall_s"] < 30


@pytest.mark.app
def test_a_path_over_its_memory_cap_is_out_of_memory(tmp_path):
    # n = 4000 is still the dense model; iLQR's 20 Jacobians (n, n) alone are 2.6 GB: their
    # allocation fails in the child under a 1.5 GB cap
    run_app("scaling", f"hydra.run.dir={tmp_path}", "experiment=scaling_quick", "rom=none",
            "system.n=4000", "scaling.memory_limit_gb=1.5", "logger=none")
    rec = json.loads((tmp_path / "results.json").read_text())["paths"]["fom"]
    assert rec["status"] == "out_of_memory" and rec["memory_limit_gb"] == 1.5
    assert any(m in rec["error"] for m in runner.OOM_MESSAGES) and rec["peak_rss_gb"] < 1.5


def test_solve_for_a_near_flat_fit_is_infinite_not_an_overflow():
    flat = fitting.power_law_fit([10, 20, 40], [1.0, 1.0001, 1.0002])
    assert flat.solve_for(600.0) == math.inf
    steep = fitting.power_law_fit([10, 20, 40], [1.0, 4.0, 16.0])
    assert steep.solve_for(16.0) == pytest.approx(40.0)
    falling = fitting.power_law_fit([10, 20], [2.0, 1.0])
    assert falling.solve_for(600.0) == math.inf
