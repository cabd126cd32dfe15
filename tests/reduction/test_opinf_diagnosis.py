"""Operator inference says when its regularizer choice cannot be trusted (a fit shrunk to a ROM
without dynamics at the edge of the grid, one no better than a trivial prediction, or none
that stays bounded), instead of handing over a degenerate ROM quietly."""

import numpy as np
import pytest

from tests.reduction.test_quadratic_roms import known_system
from torch_ilqr import reduction


def test_diagnosis_of_scores():
    grid = {(a, b): 0.5 for a in (1e-2, 1.0) for b in (1e-2, 1.0, 1e2)}
    assert reduction.fit_diagnosis(dict(grid), (1e-2, 1.0)) is None  # interior λ_quad
    assert reduction.fit_diagnosis(dict(grid), (1e-2, 1e-2)) is None  # lower edge: ok
    assert "largest of the grid in component(s) [1]" in reduction.fit_diagnosis(grid, (1e-2, 1e2))
    assert "[0, 1]" in reduction.fit_diagnosis(grid, (1.0, 1e2))
    assert "blew up" in reduction.fit_diagnosis({1.0: np.inf, 2.0: np.inf}, 1.0)
    assert "trivial" in reduction.fit_diagnosis({1.0: 0.95, 2.0: 1.5}, 1.0)
    assert reduction.fit_diagnosis({1.0: 0.85, 2.0: 1.5}, 1.0) is None
    # the persistence prediction x_r(t) = x_r(0) of nearly constant states is hard to beat
    still = np.ones((5, 2)) + 1e-3 * np.arange(5)[:, None]
    assert "trivial" in reduction.fit_diagnosis({1.0: 0.1, 2.0: 0.2}, 1.0,
                                                validation_states=still)


def _data(seed=2):
    truth = known_system(r=3, m=1, seed=seed)
    dt, N = 0.01, 300
    t = np.arange(N) * dt
    U = 0.5 * np.sin(3 * t)[:, None]
    X = reduction.simulate_backward_euler(truth, np.array([0.3, -0.2, 0.1]), U, dt)
    Uv = 0.4 * np.cos(2 * t)[:, None]
    Xv = reduction.simulate_backward_euler(truth, np.array([-0.1, 0.2, 0.0]), Uv, dt)
    return reduction.backward_differences(X, U, dt), (Xv, Uv, dt)


def test_a_grid_of_large_regularizers_is_warned_about(recwarn):
    (states, ddts, inputs), val = _data()
    reduction.select_regularization(states, ddts, inputs, val, grid=[1e-9, 1e-3, 1.0])
    assert not [w for w in recwarn if issubclass(w.category, reduction.ReductionWarning)]
    # with noisy derivatives (10 % of their peak, seeded) a small λ overfits the noise: the
    # larger λ of the grid wins by a margin of the problem (validation errors 0.76 against
    # 0.15), not by rounding -- on exact data every λ <= 1e-9 scores ~2e-12, a tie that
    # the BLAS's rounding breaks either way
    noisy = ddts + 0.1 * np.abs(ddts).max() * np.random.default_rng(0).standard_normal(
        ddts.shape)
    with pytest.warns(reduction.ReductionWarning, match="largest of the grid"):
        best, scores = reduction.select_regularization(states, noisy, inputs, val,
                                                       grid=[1e-4, 1e-1])
    assert best.regularization == 1e-1 and scores[1e-1] < 0.3 < 0.6 < scores[1e-4]
    with pytest.warns(reduction.ReductionWarning, match="trivial prediction"):
        best, _ = reduction.select_regularization(states, ddts, inputs, val, grid=[1e6, 1e8])
    assert best.regularization == 1e6 and np.linalg.norm(best.A) < 1e-2  # shrunk to ~0
