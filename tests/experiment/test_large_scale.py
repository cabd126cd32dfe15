"""The large-scale study: its config, the phase meter, the report's verdicts on synthetic
series, and a seconds-long n = 100 / 400 study run through ``run`` and the report."""

import json
import math

import pytest
import torch
import yaml

from tests.experiment.helpers import CONF, compose_app, run_in_process
from torch_ilqr.experiment import large_scale_report as report
from torch_ilqr.experiment.large_scale import PhaseMeter, current_rss_gb

PHASES = ["build", "uncontrolled"] + [f"{m}/{s}" for m in ("bt", "lqgbt")
                                      for s in ("balance", "reduce", "rom_ilqr", "open_loop",
                                                "feedback")]
QUICK = ("system.horizon=40", "logger.tensorboard=false")


def test_config_is_the_mesh_consistent_preset():
    cfg = compose_app("large_scale")
    s = cfg.system
    assert (s.name, s.input_matrix, s.outputs, s.state_cost, s.sparse) == (
        "burgers", "galerkin", 5, "mass", True)
    assert (s.state_weight, s.input_weight, s.horizon, s.dt) == (1.0, 0.01, 500, 0.01)
    assert (cfg.rom.method, cfg.rom.order, cfg.solver.name, cfg.threads) == ("both", 5,
                                                                             "robust", 1)
    assert cfg.large_scale.fom_max_n == 200 and cfg.large_scale.feedback


def test_schema_rejects_bad_keys_and_types():
    from hydra.errors import ConfigCompositionException

    for bad in ("large_scale.bogus=1", "large_scale.feedback=maybe", "system.bogus=2",
                "large_scale.fom_max_n=many"):
        with pytest.raises(ConfigCompositionException):
            compose_app("large_scale", [bad])


def test_sweep_preset_lists_the_meshes():
    preset = yaml.safe_load((CONF / "experiment" / "large_scale_n.yaml").read_text())
    assert preset["hydra"]["sweeper"]["params"]["system.n"] == "100,1000,10000,100000,1000000"
    assert compose_app("large_scale", ["experiment=large_scale_n"]).system.n == 101


def test_phase_meter_sees_an_allocation():
    meter = PhaseMeter(sample_ms=5.0)
    before = current_rss_gb()
    with meter.phase("alloc"):
        block = torch.ones(25_000_000, dtype=torch.float64)  # 0.2 GB, pages touched
        del block
    p = meter.phases["alloc"]
    assert p["peak_rss_gb"] >= before + 0.15 and p["wall_s"] > 0 and p["cpu_s"] >= 0
    with pytest.raises(ValueError, match="sample_ms"):
        PhaseMeter(sample_ms=0)


def test_convergence_verdict_and_comparison():
    changes = report.relative_changes([(10, 2.0), (100, 1.9), (1000, 1.899)])
    assert changes[0]["change"] == pytest.approx(0.1 / 1.9)
    assert report.converges(changes, 1e-2) is True
    assert report.converges(report.relative_changes([(10, 1.0), (100, 1.001), (1000, 1.5)]),
                            1e-2) is False
    assert report.converges([], 1e-2) is None
    second = report.relative_changes([(10, 1.0 + 1e-2), (100, 1.0 + 1e-4), (1000, 1.0 + 1e-6)])
    assert report.observed_order(second) == pytest.approx(2.0, abs=0.01)
    assert report.observed_order(second[:1]) is None and report.floor(second) is None
    floored = second + report.relative_changes([(1000, 1.0 + 1e-6), (10000, 1.0 + 1e-3)])
    assert report.observed_order(floored) == pytest.approx(2.0, abs=0.01)
    assert report.floor(floored) == pytest.approx(1e-3, rel=1e-2)
    jobs = [{"n": n, "bt": {"fom_cost_open_loop": bt, "fom_cost_feedback": 1.0},
             "lqgbt": {"fom_cost_open_loop": lq, "fom_cost_feedback": 1.1}}
            for n, bt, lq in ((10, 1.0, 0.9), (100, 1.0, 1.2), (1000, 1.0, 1.3))]
    comp = report.comparison(jobs, ["bt", "lqgbt"])
    assert comp["open_loop"]["holds"] and comp["feedback"]["holds"]
    assert [r["n"] for r in comp["open_loop"]["meshes"]] == [100, 1000]
    assert comp["open_loop"]["meshes"][-1]["gap"] == pytest.approx(0.3)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The study at n = 100 and 400, N = 40: {n: results} and the sweep folder."""
    root = tmp_path_factory.mktemp("large_scale")
    results = {n: run_in_process("large_scale", root / f"system.n={n}", f"system.n={n}",
                                 *QUICK) for n in (100, 400)}
    return results, root


@pytest.mark.app
def test_study_results(study):
    results, _ = study
    for n, res in results.items():
        assert res["n"] == n and res["horizon"] == 40
        for key in ("phases", "bt", "lqgbt", "uncontrolled_cost", "process_peak_rss_gb"):
            assert key in res
        assert set(PHASES) <= set(res["phases"])
        assert all(p["wall_s"] >= 0 and p["peak_rss_gb"] > 0 for p in res["phases"].values())
        for m in ("bt", "lqgbt"):
            e = res[m]
            for key in ("fom_cost_open_loop", "fom_cost_feedback"):
                assert math.isfinite(e[key]) and e[key] < res["uncontrolled_cost"]
            assert e["rom_iterations"] > 0 and len(e["ranks"]) == 2
        assert res["bt"]["num_exact"] == 1 and res["bt"]["singular_values"][0] == "inf"
    assert results[400]["bt"]["solver"] == "low_rank" and results[400]["bt"]["iterations"]
    assert "fom_ilqr" in results[100] and "fom_ilqr" not in results[400]  # fom_max_n = 200


@pytest.mark.app
def test_report_on_the_study(study, tmp_path):
    _, root = study
    jobs = report.read_jobs([root])
    assert [job["n"] for job in jobs] == [100, 400]
    md, summary = report.write(jobs, tmp_path, clock="wall", min_n=100)
    text = (tmp_path / "large_scale.md").read_text()
    assert text == md and "| n | uncontrolled |" in text and "## Mesh convergence" in text
    assert (tmp_path / "fig_large_scale_times.png").stat().st_size > 0
    assert (tmp_path / "fig_large_scale_costs.png").stat().st_size > 0
    saved = json.loads((tmp_path / "large_scale.json").read_text())
    assert saved["n"] == [100, 400] and saved["fits"]["bt/balance"]["all"]["points"] == 2
    assert set(summary["convergence"]) == {"uncontrolled", "bt/open_loop", "bt/feedback",
                                           "lqgbt/open_loop", "lqgbt/feedback"}
    assert summary["comparison"]["open_loop"]["meshes"][-1]["n"] == 400


def test_cost_in_time_blocks_is_the_cost(monkeypatch):
    import torch_ilqr as ti
    from torch_ilqr.costs import quadratic as cost_module
    from torch_ilqr.experiment.large_scale import max_abs

    p = ti.problems.burgers(n=50, horizon=7, input_matrix="galerkin", outputs=5,
                            state_cost="mass", sparse=True, input_weight=0.01)
    U = 0.1 * torch.randn(2, 7, 5, dtype=torch.float64)
    X = p.dynamics.rollout(p.x0.expand(2, -1), U)
    whole = p.cost.evaluate(X, U)
    ref = (p.cost.running(X[:, :-1], U).sum(-1) + p.cost.terminal(X[:, -1]))
    torch.testing.assert_close(whole, ref, rtol=1e-14, atol=0)
    for steps in (1, 3, 7):
        monkeypatch.setattr(cost_module, "BLOCK_ENTRIES", steps * 2 * 50)
        torch.testing.assert_close(p.cost.evaluate(X, U), whole, rtol=1e-13, atol=0)
    assert max_abs(X) == float(X.abs().max())
