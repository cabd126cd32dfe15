"""The full Burgers reproduction (minutes): ``python -m pytest -m slow``.

Pins the numbers the README reports, measured with the default configuration (thesis setup:
n = 101, point-sampled inputs, backward Euler, N = 500, tol 3e-5, zero initial control).
"""

import json

import pytest

from tests.experiment.helpers import run_app

MEASURED = {  # consistent linearization, r = 5
    "bt": {"rom_cost": 26.1855, "fom_cost": 95.62, "iterations": 3},
    "lqgbt": {"rom_cost": 24.7888, "fom_cost": 100.2, "iterations": 3},
}


@pytest.mark.slow
@pytest.mark.app
def test_full_burgers_reproduction(tmp_path):
    run_app("burgers", f"hydra.run.dir={tmp_path}")
    res = json.loads((tmp_path / "results.json").read_text())
    cl = res["closed_loop"]
    for m, ref in MEASURED.items():
        assert cl[m]["converged"] and cl[m]["iterations"] == ref["iterations"]
        assert cl[m]["rom_cost"] == pytest.approx(ref["rom_cost"], rel=1e-4)
        assert cl[m]["fom_cost"] == pytest.approx(ref["fom_cost"], rel=1e-3)
    assert cl["fom_ilqr"]["cost"] == pytest.approx(81.85, rel=1e-3)
    ab = res["thesis_linearization"]
    for m in ("bt", "lqgbt"):  # the published 77.3/165.7 and 48.5/130.9 are of this kind
        assert 40 < ab[m]["rom_cost"] < 100 and 120 < ab[m]["fom_cost"] < 180
        assert ab[m]["iterations"] > 100
    errors = res["open_loop"]["errors"]
    assert errors["bt"]["5"] < 0.01 and errors["lqgbt"]["5"] < 0.03
    assert res["hsv"]["bt"]["num_exact"] == 1
