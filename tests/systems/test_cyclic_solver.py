"""The one cyclic tridiagonal solver (systems.cyclic: the corner split, its LAPACK factor and
its compiled Thomas kernel) against independent dense and banded solves.

Tolerance: a backward-stable solve of T x = b has a relative forward error <= c n eps κ(T)
(Higham, Accuracy and Stability, §7.2 and §9.6: the backward error of tridiagonal elimination
grows at most linearly in n); the solver's and the reference's errors add, so the two agree
to 2 c n eps κ(T) with c = 10."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse

from torch_ilqr.reduction.shifted_solves import _cyclic_diagonals, _ShiftedSolver
from torch_ilqr.systems import compiled
from torch_ilqr.systems.cyclic import (
    CyclicFactor,
    SingularCyclicMatrix,
    solve_cyclic,
    transposed_diagonals,
)

EPS = np.finfo(np.float64).eps


def _dense(D: np.ndarray) -> np.ndarray:
    n = D.shape[1]
    T = np.zeros((n, n), D.dtype)
    i = np.arange(n)
    for k, shift in enumerate((-1, 0, 1)):
        T[i, (i + shift) % n] = D[k]
    return T


def _diagonals(n: int, dominance: float, seed: int, complex_part: bool = False) -> np.ndarray:
    rng = np.random.default_rng(seed)
    D = rng.standard_normal((3, n))
    if complex_part:
        D = D + 1j * rng.standard_normal((3, n))
    D[1] += dominance * np.sign(D[1].real)
    return D


def _tolerance(T: np.ndarray) -> float:
    return 2 * 10 * T.shape[0] * EPS * np.linalg.cond(T)


def _relative(x, reference) -> float:
    return np.linalg.norm(x - reference) / np.linalg.norm(reference)


# dominance 4: row diagonally dominant (the compiled kernel's case); 0.3: not (LAPACK's)
CASES = [(n, dominance, complex_part) for n in (3, 17, 200) for dominance in (4.0, 0.3)
         for complex_part in (False, True)]


@pytest.mark.parametrize(("n", "dominance", "complex_part"), CASES)
@pytest.mark.parametrize("transpose", [False, True])
@pytest.mark.parametrize("compiled_path", [True, False])
def test_solve_cyclic_matches_a_dense_solve(n, dominance, complex_part, transpose, compiled_path):
    D = _diagonals(n, dominance, seed=n, complex_part=complex_part)
    T = _dense(D)
    b = np.random.default_rng(1).standard_normal((n, 3))
    reference = scipy.linalg.solve(T.T if transpose else T, b)
    x = solve_cyclic(D, b, transpose=transpose, compiled_path=compiled_path)
    assert _relative(x, reference) <= _tolerance(T)
    assert _relative(solve_cyclic(D, b[:, 0], transpose), reference[:, 0]) <= _tolerance(T)
    factor = CyclicFactor(D)
    assert _relative(factor.solve(b, transpose), reference) <= _tolerance(T)
    assert np.array_equal(_dense(transposed_diagonals(D)), T.T)


@pytest.mark.parametrize("n", [5, 64])
def test_zero_corners_match_solve_banded(n):
    D = _diagonals(n, 0.5, seed=2 * n)
    D[0, 0] = D[2, -1] = 0.0  # no corners: an ordinary tridiagonal matrix
    banded = np.zeros((3, n))
    banded[0, 1:], banded[1], banded[2, :-1] = D[2, :-1], D[1], D[0, 1:]
    b = np.random.default_rng(3).standard_normal(n)
    reference = scipy.linalg.solve_banded((1, 1), banded, b)
    assert _relative(solve_cyclic(D, b), reference) <= _tolerance(_dense(D))


def test_singular_matrices_are_refused():
    ones = np.ones((3, 6))  # x_{i-1} + x_i + x_{i+1}: (1, -1, 0, 1, -1, 0) in its null space
    for compiled_path in (True, False):
        with pytest.raises(SingularCyclicMatrix):
            solve_cyclic(ones, np.ones(6), compiled_path=compiled_path)
    with pytest.raises(SingularCyclicMatrix):
        CyclicFactor(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="diagonals must have shape"):
        solve_cyclic(np.ones((2, 5)), np.ones(5))


@pytest.mark.parametrize("transpose", [False, True])
@pytest.mark.parametrize("p", [0.7, 0.3 + 0.8j])
def test_shifted_solves_of_a_cyclic_pencil_match_a_dense_solve(p, transpose):
    n = 40
    F = scipy.sparse.csr_array(_dense(_diagonals(n, 3.0, seed=5)))
    G = scipy.sparse.csr_array(_dense(_diagonals(n, 3.0, seed=6)))
    assert np.array_equal(_dense(_cyclic_diagonals(F, n)), F.toarray())
    solve = _ShiftedSolver(F, G)
    assert solve.uses_fast_path
    M = F.toarray() + (p if np.iscomplexobj(p) else p.real) * G.toarray()
    b = np.random.default_rng(7).standard_normal((n, 2))
    reference = scipy.linalg.solve(M.T if transpose else M, b)
    assert _relative(solve(p, b, transpose), reference) <= _tolerance(M)


@pytest.mark.skipif(not compiled.available(), reason="numba not installed")
def test_the_compiled_kernel_and_lapack_agree_on_dominant_matrices():
    D = _diagonals(300, 4.0, seed=9)
    b = np.random.default_rng(4).standard_normal((300, 2))
    fast = solve_cyclic(D, b, compiled_path=True)
    lapack = solve_cyclic(D, b, compiled_path=False)
    assert _relative(fast, lapack) <= _tolerance(_dense(D))


@pytest.mark.parametrize("n", [6, 50])
def test_the_in_place_newton_solve_reports_a_singular_matrix(n):
    # the periodic Laplacian (constants in its null space): T of the corner split is regular,
    # only the corner correction is singular; the solve must say so instead of returning the
    # correction's huge quotient (it returned ~1e16 or inf as a success)
    import torch

    from torch_ilqr.systems.cyclic import solve_cyclic_destroying

    laplacian = np.stack([np.ones(n), -2.0 * np.ones(n), np.ones(n)])
    out = torch.empty(n, dtype=torch.float64)
    ok = solve_cyclic_destroying(*laplacian.copy(), np.ones(n), np.empty((2, n)), out)
    assert not ok and torch.isnan(out).all()
    for compiled_path in (True, False):
        with pytest.raises(SingularCyclicMatrix):
            solve_cyclic(laplacian, np.ones(n), compiled_path=compiled_path)
