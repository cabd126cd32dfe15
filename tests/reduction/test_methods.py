"""balanced_truncation / lqg_balanced_truncation with E and method="dense" | "low_rank" | "auto":
the two paths agree, the bases are E-biorthogonal, and auto picks by sparsity and size."""

import numpy as np
import pytest
import scipy.sparse
import torch

from torch_ilqr.reduction import balanced_truncation, lqg_balanced_truncation
from torch_ilqr.reduction.balanced import LOW_RANK_MIN_STATES
from torch_ilqr.systems.burgers import averaging_outputs, galerkin_inputs, mass_stiffness


def burgers(n: int, eps: float = 5e-4):
    M, K = mass_stiffness(n)
    return (scipy.sparse.csc_matrix(-eps * K), galerkin_inputs(n, 5),
            averaging_outputs(n, 5).toarray(), scipy.sparse.csc_matrix(M))


@pytest.mark.parametrize("reduce", [balanced_truncation, lqg_balanced_truncation])
def test_dense_and_low_rank_agree_with_a_mass_matrix(reduce):
    A, B, C, E = burgers(300)
    dense = reduce(A, B, C, 5, E=E, method="dense")  # 5: pairs kept whole
    low = reduce(A, B, C, 5, E=E, method="low_rank")
    for proj in (dense, low):
        assert proj.E is not None
        EV = np.asarray(proj.E @ proj.V)
        np.testing.assert_allclose(proj.W.T @ EV, np.eye(5), rtol=0, atol=1e-9)
    k = 10
    d, lo = dense.singular_values[:k], low.singular_values[:k]
    finite = np.isfinite(d)
    assert (np.isinf(lo) == ~finite).all()
    np.testing.assert_allclose(lo[finite], d[finite], rtol=1e-6)
    # the same ROM transfer function at a few frequencies (bases differ by signs)
    for w in (0.1, 1.0, 10.0):
        G = []
        for proj in (dense, low):
            Ar, Br, Cr = proj.reduce(A, B, C)
            G.append(Cr @ np.linalg.solve(1j * w * np.eye(5) - Ar, Br))
        np.testing.assert_allclose(G[1], G[0], rtol=1e-6, atol=1e-9)


def test_auto_picks_low_rank_for_large_sparse_input_only():
    A, B, C, E = burgers(LOW_RANK_MIN_STATES)
    assert balanced_truncation(A, B, C, 3, E=E).solver_info is not None  # low-rank
    small = burgers(LOW_RANK_MIN_STATES - 50)
    assert balanced_truncation(*small[:3], 3, E=small[3]).solver_info is None  # dense
    dense_input = balanced_truncation(A.toarray(), B, C, 3, E=E.toarray())
    assert dense_input.solver_info is None and dense_input.E is not None


@pytest.mark.filterwarnings("ignore:Sparse invariant checks")
def test_torch_sparse_input_and_option_checks():
    A, B, C, E = burgers(250)
    coo = A.tocoo()
    At = torch.sparse_coo_tensor(np.vstack([coo.row, coo.col]), coo.data, coo.shape)
    a = balanced_truncation(At, B, C, 3, E=E)
    b = balanced_truncation(A, B, C, 3, E=E)
    np.testing.assert_allclose(a.singular_values[:5], b.singular_values[:5], rtol=1e-12)
    with pytest.raises(ValueError, match="method must be one of"):
        balanced_truncation(A, B, C, 3, E=E, method="sign")
    with pytest.raises(ValueError, match="for method='low_rank' only"):
        balanced_truncation(A, B, C, 3, E=E, method="dense", max_iter=5)
    with pytest.raises(ValueError, match="E must have the shape of A"):
        balanced_truncation(A.toarray(), B, C, 3, E=np.eye(3), method="dense")
