"""The saturation apps end to end on tiny settings: bounds hold, the sweep is ordered."""

import math

import pytest

from tests.experiment.helpers import run_app, run_in_process


@pytest.mark.app
def test_pendulum_torque_limit_app(tmp_path):
    res = run_in_process("pendulum_torque_limit", tmp_path, "system.horizon=60",
                         "saturation.u_max=4.0", "solver.max_iter=60", "solver.progress=false")
    assert res["bounded"]["max_abs_u"] <= 4.0 < res["unbounded"]["max_abs_u"]
    assert res["bounded"]["cost"] >= res["unbounded"]["cost"]
    assert (tmp_path / "pendulum_torque_limit.png").exists()


@pytest.mark.app
def test_burgers_saturation_app(tmp_path):
    res = run_in_process("burgers_saturation", tmp_path, "system.n=24", "system.horizon=40",
                         "rom.order=3", "saturation.fractions=[0.5,0.1]", "solver.max_iter=40",
                         "solver.progress=false")
    rows = res["sweep"]
    assert rows[0]["u_max"] == "inf" or math.isinf(float(rows[0]["u_max"]))
    for row in rows[1:]:
        assert row["max_abs_u"] <= row["u_max"] * (1 + 1e-12)
    # a tighter bound cannot lower the ROM cost
    assert rows[0]["rom_cost"] <= rows[1]["rom_cost"] <= rows[2]["rom_cost"]
    assert (tmp_path / "burgers_saturation.png").exists()


@pytest.mark.app
def test_saturation_entry_point_runs(tmp_path):
    run_app("pendulum_torque_limit", "system.horizon=20", "solver.max_iter=5",
            "solver.progress=false", "logger.tensorboard=false", f"hydra.run.dir={tmp_path}")
    assert (tmp_path / "results.json").exists()
