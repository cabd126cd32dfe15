"""The 2-D finite-element app (experiments/pde2d.py) at tiny meshes: results.json, the full-model
costs of the ROM controls, Fisher-KPP's state norm, figures and TensorBoard images."""

import math

import pytest

from tests.experiment.helpers import compose_app, run_app, run_in_process

pytest.importorskip("skfem", reason="the 2-D FEM problems need scikit-fem (extra 'fem')")

TINY = ["system.n_side=8", "rom.orders=[4,8]", "solver.progress=false"]  # n = 36
ROW_KEYS = {"rom_cost", "rom_iterations", "rom_status", "open_loop", "feedback",
            "norm_open_loop", "norm_feedback", "final_norm_open_loop", "final_norm_feedback"}


def test_config_composes_for_both_models():
    for model in ("burgers2d", "fisher2d"):
        cfg = compose_app("pde2d", [f"system={model}"])
        assert cfg.system.name == model and cfg.system.n_side == 32
        assert cfg.rom.method == "both" and list(cfg.rom.orders) == [6, 9, 12]
        assert cfg.pde2d.x0_input == "snapshots"


@pytest.fixture(scope="module", params=["burgers2d", "fisher2d"])
def tiny(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param)
    return out, run_in_process("pde2d", out, f"system={request.param}", *TINY)


def test_results_and_feedback_beats_uncontrolled(tiny):
    out, r = tiny
    assert r["status"] == "ok" and r["n"] == 36 and r["orders"] == [4, 8]
    assert r["methods"] == ["bt", "lqgbt"]
    assert len(r["state_norm_uncontrolled"]) == r["horizon"] + 1
    for method in r["methods"]:
        assert 0 <= r[method]["x0_error"] < 1
        for order in ("4", "8"):
            row = r[method]["by_order"][order]
            assert ROW_KEYS <= set(row)
            assert len(row["norm_feedback"]) == r["horizon"] + 1
        # the ROM's LQR gains on the full nonlinear model cost less than doing nothing
        assert r[method]["by_order"]["8"]["feedback"] < r["uncontrolled_cost"]
    assert set(r["phase_s"]) >= {"build", "uncontrolled", "bt/balance", "bt/rom_ilqr",
                                 "bt/deploy", "lqgbt/deploy", "figures"}
    for name in ("fig_costs_by_order", "fig_state_norm", "fig_field"):
        assert (out / f"{name}.png").stat().st_size > 0
    assert list((out / "tb").glob("events.out.tfevents.*"))


def test_fisher_state_decays_under_feedback_and_grows_uncontrolled(tiny):
    _, r = tiny
    if r["model"] != "fisher2d":
        pytest.skip("the Fisher-KPP claim")
    start = r["state_norm_uncontrolled"][0]
    assert r["state_norm_uncontrolled"][-1] > 1.5 * start  # the unstable u = 0 is left
    for method in r["methods"]:
        for row in r[method]["by_order"].values():
            assert row["final_norm_feedback"] < start
            assert math.isfinite(row["feedback"])


def test_field_images_are_in_tensorboard(tiny):
    out, _ = tiny
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(out / "tb"), size_guidance={"images": 0})
    ea.Reload()
    assert {"figures/fig_field", "figures/fig_state_norm"} <= set(ea.Tags()["images"])


def test_bad_x0_input_is_named(tmp_path):
    with pytest.raises(ValueError, match="pde2d.x0_input"):
        run_in_process("pde2d", tmp_path, "pde2d.x0_input=bogus", *TINY)


@pytest.mark.app
def test_app_runs_as_a_script(tmp_path):
    run_app("pde2d", "system=fisher2d", *TINY, "rom.method=lqgbt", f"hydra.run.dir={tmp_path}")
    assert (tmp_path / "results.json").exists() and (tmp_path / "fig_field.png").exists()
