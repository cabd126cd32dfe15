"""The ROM-comparison app: defaults, and a seconds-long run of every family."""

import json
import math

import pytest

from tests.experiment.helpers import compose_app, run_app
from torch_ilqr.experiment.rom_families import FAMILY_METHODS


def test_defaults_are_the_thesis_setup_and_every_family():
    cfg = compose_app("burgers_rom_comparison")
    assert cfg.system.name == "burgers" and list(cfg.rom.orders) == list(range(1, 26))
    assert list(cfg.rom_comparison.methods) == list(FAMILY_METHODS)
    assert cfg.closed_loop.fom_baseline


@pytest.mark.app
def test_rom_comparison_tiny(tmp_path):
    run_app("burgers_rom_comparison", f"hydra.run.dir={tmp_path}", "system.n=16",
            "system.horizon=30", "rom.orders=[2,4]", "rom_comparison.max_iter=10",
            "solver.progress=false", "closed_loop.fom_max_iter=3", "threads=1",
            "rom_comparison.opinf_grid=[1e-2]", "rom_comparison.opinf_quadratic_grid=[1,100]",
            "rom_comparison.training=[zero,random,fom_optimal]")
    res = json.loads((tmp_path / "results.json").read_text())
    assert set(res["by_method"]) == set(FAMILY_METHODS)
    for m, by in res["by_method"].items():
        assert set(by) == {"2", "4"}
        for row in by.values():
            assert row["iterations"] >= 0 and isinstance(row["bounded"], bool)
            if row["bounded"]:
                assert 0 <= float(row["error"]) < math.inf
        assert res["setup_s"][m] >= 0
    assert set(res["opinf_regularization"]) == {"2", "4"}
    assert set(res["opinf_fit"]) == {"2", "4"}  # "ok" or why the fit is untrusted
    assert res["fom_ilqr"]["cost"] > 0
    assert "| QB-BT |" in (tmp_path / "rom_comparison.md").read_text()
    for fig in ("fig_rom_open_loop_errors", "fig_rom_fom_cost_open_loop",
                "fig_rom_fom_cost_feedback"):
        assert (tmp_path / f"{fig}.png").exists()
    assert any((tmp_path / "tb").iterdir())
