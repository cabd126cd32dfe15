"""The beyond-the-thesis apps: configs compose, and seconds-long versions run end to end
(burgers_feedback as a Hydra app in a subprocess, the other two through their run())."""

import json
import math

import pytest

from tests.experiment.helpers import compose_app, read_scalars, run_app, run_in_process

TINY = ["system.n=16", "system.horizon=20", "rom.order=3", "solver.max_iter=15",
        "solver.progress=false", "closed_loop.fom_max_iter=3", "mpc.interval=10",
        "mpc.horizon=null", "threads=1"]


@pytest.mark.parametrize("app", ["burgers_feedback", "burgers_robustness", "coarse_to_fine"])
def test_defaults_are_the_thesis_burgers_setup(app):
    cfg = compose_app(app)
    assert (cfg.system.n, cfg.system.m, cfg.system.viscosity) == (101, 5, 5e-4)
    assert (cfg.system.dt, cfg.system.horizon, cfg.system.method) == (0.01, 500,
                                                                      "backward_euler")
    assert cfg.system.input_matrix == "point_sampled" and cfg.rom.order == 5
    assert cfg.rom.method == "both" and cfg.solver.tol == 3e-5 and not cfg.solver.line_search


def test_feedback_sweep_defaults_and_schema():
    cfg = compose_app("burgers_feedback")
    assert list(cfg.rom.orders) == list(range(1, 26, 2))
    assert cfg.mpc.interval == 25 and cfg.mpc.horizon == 50 and cfg.mpc.resolve_max_iter == 1
    assert cfg.feedback.restriction == "galerkin"
    from hydra.errors import ConfigCompositionException

    for bad in ("mpc.interval=soon", "mpc.bogus=1", "robustness.seeds=many"):
        with pytest.raises(ConfigCompositionException):
            compose_app("burgers_feedback", [bad])


@pytest.mark.app
def test_burgers_feedback_tiny(tmp_path):
    run_app("burgers_feedback", f"hydra.run.dir={tmp_path}", *TINY, "rom.orders=[1,3]")
    res = json.loads((tmp_path / "results.json").read_text())
    for m in ("bt", "lqgbt"):
        e = res[m]
        for k in ("open_loop", "feedback", "mpc"):
            assert isinstance(e[k], float) and 0 < e[k] < 1e3, (m, k, e[k])
        assert e["mpc_timing"]["resolves"] == 2 and set(e["by_order"]) == {"1", "3"}
        assert e["by_order"]["3"]["feedback"] == pytest.approx(e["feedback"], rel=1e-6)
    assert res["fom_ilqr"]["cost"] > 0 and res["fom_ilqr"]["wall_time_s"] > 0
    assert "| BT |" in (tmp_path / "feedback.md").read_text()
    for fig in ("fig_feedback_by_order", "fig_feedback_output_norm", "fig_mpc_resolve_times"):
        assert (tmp_path / f"{fig}.png").exists()
    assert len(read_scalars(tmp_path / "tb", "mpc/bt/resolve_s")) == 2


@pytest.mark.app
def test_burgers_robustness_tiny(tmp_path):
    res = run_in_process("burgers_robustness", tmp_path, *TINY, "robustness.seeds=2",
                         "rom.method=bt", "logger=none", "feedback.restriction=least_squares")
    assert len(res["viscosity_factors"]) == 2
    assert all(0.5 <= f <= 2.0 for f in res["viscosity_factors"])
    assert "lqgbt" not in res
    for s in ("initial", "noise", "mismatch"):
        for k in ("open_loop", "feedback", "mpc"):
            st = res["bt"][s][k]
            assert len(st["costs"]) == 2 and st["non_finite"] == 0
            assert math.isfinite(st["median"]) and st["p10"] <= st["median"] <= st["p90"]
    assert "| BT, mismatch |" in (tmp_path / "robustness.md").read_text()


@pytest.mark.app
def test_coarse_to_fine_tiny(tmp_path):
    tiny = [o for o in TINY if not o.startswith("mpc.")]  # this app has no MPC
    res = run_in_process("coarse_to_fine", tmp_path, *tiny, "coarse_to_fine.horizons=[10,20]",
                         "coarse_to_fine.toy_horizons=[5]", "coarse_to_fine.toy_coarse=[2]",
                         "coarse_to_fine.pendulum_horizons=[10,20]", "rom.method=bt",
                         "logger=none")
    toy = res["toy"]["5"]
    assert toy["zero_start"]["iterations"] == 17 and toy["constant_start"]["iterations"] == 17
    assert [lv["iterations"] for lv in toy["from_2_zoh"]["levels"]] == [8, 15]
    assert res["pendulum"]["20"]["zero_start"]["iterations"] == 6
    for key in ("bt", "fom"):
        assert len(res["burgers"][key]["coarse_to_fine"]["levels"]) == 2
    assert "| toy N |" in (tmp_path / "c2f.md").read_text()
