"""ReductionWarning names the user's line, not a line inside the library."""

import warnings

import numpy as np
import pytest

import torch_ilqr as ti


def test_reduction_warning_points_at_the_caller():
    A = np.diag([-1.0, -2.0, -3.0])
    B = np.array([[1.0], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ti.reduction.balanced_truncation(A, B, C, order=3)  # rank 1: the order is capped
    hits = [w for w in caught if issubclass(w.category, ti.reduction.ReductionWarning)]
    assert hits, "expected a ReductionWarning for an order above the numerical rank"
    assert hits[0].filename == __file__


def test_a_warnings_filter_on_the_caller_turns_it_into_an_error():
    A, B, C = np.diag([-1.0, -2.0]), np.array([[1.0], [0.0]]), np.array([[1.0, 0.0]])
    with warnings.catch_warnings():
        warnings.filterwarnings("error", category=ti.reduction.ReductionWarning)
        with pytest.raises(ti.reduction.ReductionWarning):
            ti.reduction.balanced_truncation(A, B, C, order=2)
