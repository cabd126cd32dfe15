"""Every config composes; every app runs end to end in a subprocess with tiny overrides."""

import json
import subprocess
import sys

import pytest

from tests.experiment.helpers import REPO, compose_app, read_scalars, run_app

APPS = ["pendulum", "two_link_arm", "burgers_hsv", "burgers_open_loop", "burgers_closed_loop",
        "burgers"]
TINY_BURGERS = ["system.n=24", "system.horizon=40", "rom.order=3", "rom.orders=[1,3]",
                "closed_loop.fom_max_iter=3", "solver.max_iter=15", "solver.progress=false"]


@pytest.mark.parametrize("app", APPS)
def test_every_app_config_composes(app):
    cfg = compose_app(app)
    assert cfg.solver.tol > 0 and cfg.system.name in ("pendulum", "two_link_arm", "burgers")


@pytest.mark.parametrize("group,options", [
    ("system", ["pendulum", "two_link_arm", "burgers"]), ("solver", ["thesis", "robust"]),
    ("rom", ["none", "bt", "lqgbt", "both"]), ("logger", ["tensorboard", "none"]),
    ("experiment", ["quick", "thesis_linearization", "rom_sweep"])])
def test_every_group_option_composes(group, options):
    for option in options:
        cfg = compose_app("burgers_closed_loop", [f"{group}={option}"])
        assert cfg is not None


def test_closed_loop_defaults_are_the_thesis_setup():
    cfg = compose_app("burgers_closed_loop")
    assert cfg.system.input_matrix == "point_sampled" and cfg.system.z0 == "sin"
    assert cfg.rom.order == 5 and cfg.solver.tol == 3e-5 and not cfg.solver.line_search
    assert cfg.solver.linearization == "consistent" and cfg.system.method == "backward_euler"
    assert (cfg.system.n, cfg.system.m, cfg.system.viscosity) == (101, 5, 5e-4)


@pytest.mark.parametrize("override", ["system.foo=1", "system.n=abc", "solver.tol=fast"])
def test_schema_rejects_unknown_keys_and_wrong_types(override):
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException):
        compose_app("burgers_closed_loop", [override])


@pytest.mark.app
@pytest.mark.parametrize("app", ["pendulum", "two_link_arm"])
def test_low_dimensional_apps(app, tmp_path):
    run_app(app, f"hydra.run.dir={tmp_path}")
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["converged"] and res["final_state_error"] < 1e-3
    assert (tmp_path / f"fig4_{1 if app == 'pendulum' else 2}_{app}.png").exists()
    costs = read_scalars(tmp_path / "tb", "ilqr/cost_best")
    assert len(costs) == res["iterations"] + 1
    assert costs == sorted(costs, reverse=True)  # decreasing every iteration
    runs = [p for p in (tmp_path / "tb").rglob("events.out.tfevents.*")]
    assert len(runs) == 1  # hparams went into the job's own run


@pytest.mark.app
def test_burgers_main_job_tiny(tmp_path):
    run_app("burgers", f"hydra.run.dir={tmp_path}", *TINY_BURGERS)
    res = json.loads((tmp_path / "results.json").read_text())
    cl = res["closed_loop"]
    for m in ("bt", "lqgbt"):
        assert cl[m]["fom_cost"] > 0 and cl[m]["rom_cost"] > 0 and cl[m]["iterations"] >= 1
    assert set(res["open_loop"]["errors"]["bt"]) == {"1", "3"}
    assert res["hsv"]["bt"]["num_exact"] == 1
    assert "| BT ROM cost" in (tmp_path / "reproduction.md").read_text()
    for fig in ("fig4_3a_bt_singular_values", "fig4_4_open_loop_errors", "fig4_7_cost",
                "fig4_8_output_norm", "fig4_9_control_norm"):
        assert (tmp_path / f"{fig}.png").exists()
    rom = read_scalars(tmp_path / "tb", "closed_loop/rom_cost/cost/member_0")  # BT, order 1
    assert rom == sorted(rom, reverse=True)


@pytest.mark.app
def test_closed_and_open_loop_apps_keys(tmp_path):
    run_app("burgers_closed_loop", f"hydra.run.dir={tmp_path / 'cl'}", *TINY_BURGERS)
    cl = json.loads((tmp_path / "cl" / "results.json").read_text())
    for m in ("bt", "lqgbt"):
        assert {"rom_cost", "fom_cost", "iterations", "converged", "wall_time_s"} <= set(cl[m])
    assert {"cost", "iterations", "wall_time_s"} <= set(cl["fom_ilqr"])
    run_app("burgers_open_loop", f"hydra.run.dir={tmp_path / 'ol'}", *TINY_BURGERS)
    ol = json.loads((tmp_path / "ol" / "results.json").read_text())
    assert set(ol["errors"]) == {"bt", "lqgbt"}
    assert all(0 <= e < 10 for by in ol["errors"].values() for e in by.values())


@pytest.mark.app
def test_library_rejection_exits_nonzero_with_its_message(tmp_path):
    proc = run_app("burgers_closed_loop", f"hydra.run.dir={tmp_path}", *TINY_BURGERS,
                   "rom.order=99", check=False)
    assert proc.returncode != 0
    assert "order" in proc.stderr and "24" in proc.stderr
    assert json.loads((tmp_path / "results.json").read_text())["status"] == "failed"


@pytest.mark.app
@pytest.mark.parametrize("launcher", ["basic", "local_processes"])
def test_two_job_multirun_and_summary(tmp_path, launcher):
    sweep = tmp_path / "sweep"
    run_app("burgers_closed_loop", f"hydra.sweep.dir={sweep}", *TINY_BURGERS,
            "closed_loop.fom_baseline=false", "rom.method=bt,lqgbt", f"hydra/launcher={launcher}",
            multirun=True)
    jobs = sorted(p.parent.name for p in sweep.glob("*/results.json"))
    assert len(jobs) == 2 and "rom.method=bt" in jobs[0] and "rom.method=lqgbt" in jobs[1]
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / "summarize.py"), str(sweep),
                           "--x", "rom.order", "--group", "rom.method"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (sweep / "summary.csv").exists() and (sweep / "summary.png").exists()
    assert "| bt |" in (sweep / "summary.md").read_text()


@pytest.mark.app
def test_a_failing_job_does_not_lose_the_others(tmp_path):
    sweep = tmp_path / "sweep"
    tiny = [o for o in TINY_BURGERS if not o.startswith("rom.order=")]
    proc = run_app("burgers_closed_loop", f"hydra.sweep.dir={sweep}", *tiny,
                   "closed_loop.fom_baseline=false", "rom.order=3,99", multirun=True,
                   check=False)
    assert proc.returncode != 0  # Hydra reports the failure at the end
    results = {p.parent.name: json.loads(p.read_text()) for p in sweep.glob("*/results.json")}
    assert len(results) == 2
    ok = [r for name, r in results.items() if "rom.order=3," in name + ","]
    failed = [r for name, r in results.items() if "rom.order=99" in name]
    assert ok[0]["bt"]["fom_cost"] > 0 and failed[0]["status"] == "failed"
    summary = subprocess.run([sys.executable, str(REPO / "experiments" / "summarize.py"),
                              str(sweep)], capture_output=True, text=True, timeout=120)
    assert summary.returncode == 0 and "1 failed" in summary.stdout
