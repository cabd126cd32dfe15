"""Low-rank BT / LQG-BT of the 2-D Burgers FEM model (sparse E = M, A = −ν K) against the dense
square-root BT / LQG-BT of the same descriptor system: Hankel (LQG characteristic) values and
ROM transfer functions at sampled frequencies."""

import numpy as np
import pytest

from torch_ilqr.reduction.balanced import balanced_truncation, lqg_balanced_truncation

pytest.importorskip("skfem")
from torch_ilqr import problems_fem  # noqa: E402

ORDER = 12
# LR-ADI / RADI stop at a relative residual of 1e-10; the leading values and the ROM (order 12,
# whose σ_12 / σ_13 gap is large) inherit that error amplified by at most the gap ratio
# σ_1 / (σ_12 − σ_13) < 10⁴ here, hence the brief's 1e-6 relative.
REL_TOL = 1e-6
FREQUENCIES = np.logspace(-2, 3, 11)


def linear_model(n_side):
    system = problems_fem.burgers2d(n_side=n_side).system
    C = system.C_matrix
    C = C.dense().numpy() if hasattr(C, "dense") else C.numpy()
    return system.A_sparse.tocsc(), system.E.tocsc(), system.B.numpy(), C


def transfer(rom, s):
    """C_r (s I − A_r)⁻¹ B_r (p, m) of the ROM (A_r, B_r, C_r)."""
    A, B, C = rom
    return C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B)


def roms(projection, A, B, C):
    V, W = projection.V, projection.W
    return W.T @ (A @ V), W.T @ B, C @ V


@pytest.mark.parametrize("n_side", [22, pytest.param(47, marks=pytest.mark.slow)])
@pytest.mark.parametrize("reduce", [balanced_truncation, lqg_balanced_truncation])
def test_low_rank_matches_dense(n_side, reduce):
    A, E, B, C = linear_model(n_side)
    low = reduce(A, B, C, ORDER, E=E, method="low_rank", tol=1e-10)
    dense = reduce(A.toarray(), B, C, ORDER, E=E.toarray(), method="dense")
    s_low, s_dense = low.singular_values[:ORDER], dense.singular_values[:ORDER]
    assert np.all(np.abs(s_low - s_dense) <= REL_TOL * s_dense[0])
    rom_low, rom_dense = roms(low, A, B, C), roms(dense, A.toarray(), B, C)
    for w in FREQUENCIES:
        G_low, G_dense = transfer(rom_low, 1j * w), transfer(rom_dense, 1j * w)
        assert np.linalg.norm(G_low - G_dense, 2) <= REL_TOL * np.linalg.norm(G_dense, 2)
