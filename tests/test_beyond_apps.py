"""The beyond-the-thesis apps: configs compose, and seconds-long versions run end to end
(burgers_feedback as a Hydra app in a subprocess, the other two through their run())."""

import importlib
import json
import math
import sys

import pytest
import torch

from tests.test_experiments import REPO, compose_app, read_scalars, run_app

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


@pytest.mark.subprocess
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


def experiments_module(name: str):
    """experiments/<name>.py (the apps import their siblings by bare name)."""
    sys.path.insert(0, str(REPO / "experiments"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(REPO / "experiments"))


def run_in_process(app: str, tmp_path, *overrides) -> dict:
    """compose + the app's run(cfg, out_dir), without Hydra's job machinery or a new Python."""
    threads = torch.get_num_threads()
    try:
        experiments_module(app).run(compose_app(app, list(overrides)), tmp_path)
    finally:
        torch.set_num_threads(threads)  # the app's setup() set its own
    return json.loads((tmp_path / "results.json").read_text())


def test_viscosity_batch_is_the_fom_at_each_members_viscosity():
    import torch_ilqr as ti

    beyond = experiments_module("_beyond")
    fom = ti.systems.Burgers(n=12, m=3, viscosity=5e-4)
    plant = beyond.ViscosityBatch(fom, torch.tensor([1.0, 4.0]))
    g = torch.Generator().manual_seed(0)
    x, u = torch.randn(2, 12, generator=g), torch.randn(2, 3, generator=g)
    for b, eps in enumerate((5e-4, 2e-3)):
        ref = ti.systems.Burgers(n=12, m=3, viscosity=eps)
        torch.testing.assert_close(plant(x, u)[b], ref(x[b], u[b]), rtol=1e-13, atol=1e-15)
        fx, fu = plant.jacobians(x, u)
        rx, ru = ref.jacobians(x[b], u[b])
        torch.testing.assert_close(fx[b], rx, rtol=1e-13, atol=1e-15)
        torch.testing.assert_close(fu[b], ru, rtol=0, atol=0)
    assert plant.select(torch.tensor([1])).factors.tolist() == [4.0]
    with pytest.raises(ValueError, match="factors must be"):
        beyond.ViscosityBatch(fom, torch.tensor([1.0, -1.0]))


def test_regrid_keeps_the_riemann_sum_cost_comparable():
    import torch_ilqr as ti

    beyond = experiments_module("_beyond")
    fine = ti.problems.burgers(n=12, m=3, horizon=40, dt=0.05)
    coarse = beyond.regrid(fine, 10)
    assert (coarse.horizon, coarse.dt) == (10, 0.2) and coarse.dynamics.dt == 0.2
    torch.testing.assert_close(coarse.cost.Q, 4.0 * fine.cost.Q, rtol=0, atol=0)
    torch.testing.assert_close(coarse.cost.R, 4.0 * fine.cost.R, rtol=0, atol=0)
    torch.testing.assert_close(coarse.cost.Qf, fine.cost.Qf, rtol=0, atol=0)
    U = 0.01 * torch.ones(1, 40, 3)  # constant controls: the two sums of u'Ru agree exactly
    torch.testing.assert_close(coarse.cost.running(torch.zeros(1, 10, 12), U[:, :10]).sum(),
                               fine.cost.running(torch.zeros(1, 40, 12), U).sum(),
                               rtol=1e-14, atol=0)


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


def test_coarse_to_fine_tiny(tmp_path):
    res = run_in_process("coarse_to_fine", tmp_path, *TINY, "coarse_to_fine.horizons=[10,20]",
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
