"""The numba kernels of the sparse backward-Euler step (``torch_ilqr.systems.compiled``) against
dense algebra and against the torch/LAPACK path they replace."""

import numpy as np
import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.systems import compiled
from torch_ilqr.systems.burgers import Burgers
from torch_ilqr.systems.cyclic import CyclicTridiagonal

pytestmark = pytest.mark.skipif(not compiled.available(), reason="numba is not installed")


def _dominant(n, seed, dtype=np.float64, margin=0.1):
    rng = np.random.default_rng(seed)
    lo, up = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    d = (np.abs(lo) + np.abs(up) + margin) * rng.choice([-1.0, 1.0], n)
    return np.stack([lo, d, up]).astype(dtype)


@pytest.mark.parametrize("n", [3, 4, 17, 1000])
def test_cyclic_solve_matches_dense(n):
    T = _dominant(n, n)
    b = np.random.default_rng(100 + n).standard_normal(n)
    out, work = np.empty(n), np.empty((2, n))
    assert compiled.cyclic_solve(T[0], T[1], T[2], b, out, work) == 0
    dense = CyclicTridiagonal(torch.from_numpy(T)).dense().numpy()
    residual = np.abs(dense @ out - b).max()
    assert residual <= 1e-13 * (np.abs(dense).sum(1).max() * np.abs(out).max() + np.abs(b).max())
    np.testing.assert_allclose(out, np.linalg.solve(dense, b), rtol=0,
                               atol=1e-12 * np.abs(out).max())
    keep = T.copy()
    compiled.cyclic_solve(T[0], T[1], T[2], b, out, work)
    np.testing.assert_array_equal(T, keep)  # inputs are kept


def test_cyclic_solve_float32():
    T = _dominant(50, 1, np.float32)
    b = np.ones(50, np.float32)
    out, work = np.empty(50, np.float32), np.empty((2, 50), np.float32)
    assert compiled.cyclic_solve(T[0], T[1], T[2], b, out, work) == 0
    dense = CyclicTridiagonal(torch.from_numpy(T.astype(np.float64))).dense().numpy()
    np.testing.assert_allclose(out, np.linalg.solve(dense, b), rtol=0, atol=1e-5)


def test_cyclic_solve_refuses_non_dominant_and_singular():
    out, work = np.empty(5), np.empty((2, 5))
    ones = np.ones(5)
    assert compiled.cyclic_solve(ones, ones, ones, ones, out, work) == 1  # |d| < |l| + |u|
    zero = np.zeros(5)
    assert compiled.cyclic_solve(zero, zero, zero, ones, out, work) == 2


def test_matvec_matches_torch():
    T = _dominant(30, 3)
    x = np.random.default_rng(4).standard_normal(30)
    out = np.empty(30)
    compiled.cyclic_matvec(T, x, out)
    ref = CyclicTridiagonal(torch.from_numpy(T)).matvec(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-15)


def _rollout(n, use_compiled, amplitude=1.0, steps=40, batch=2):
    sys_ = Burgers(n, 5, 5e-4, z0="sin", input_matrix="galerkin", sparse=True)
    dyn = ti.discretize(sys_, 0.01, "backward_euler")
    form = dyn._descriptor()
    newton = form.backward_euler_newton(0.01, batch)
    newton._compiled = use_compiled
    t = 0.01 * torch.arange(steps, dtype=torch.float64)[:, None]
    U = 0.1 * torch.sin(torch.arange(1, 6, dtype=torch.float64) * t) * torch.tensor(
        [[1.0], [-2.0]], dtype=torch.float64)[:batch, None]
    X = dyn.rollout(amplitude * sys_.x0.expand(batch, n), U)
    return X, dyn.newton_iterations


@pytest.mark.parametrize("n, amplitude", [(101, 1.0), (3000, 1.0), (101, 5.0)])
def test_newton_rollout_equals_torch_lapack_path(n, amplitude, monkeypatch):
    """The compiled rollout equals the torch/LAPACK one to the Newton tolerance
    (1e-12 (1 + max|x|)), with the same Newton iterations up to 3 % (a rounding-level
    difference can move one increment test across its tolerance).  With amplitude 5 at n = 101 the
    convection makes the Newton matrices not diagonally dominant (cell Péclet number ~50), and
    the kernel hands those solves to LAPACK (counted)."""
    statuses = []
    solve = compiled.cyclic_solve

    def counting(*args):
        statuses.append(solve(*args))
        return statuses[-1]

    monkeypatch.setattr(compiled, "cyclic_solve", counting)
    X_fast, its_fast = _rollout(n, True, amplitude)
    X_ref, its_ref = _rollout(n, False, amplitude)
    assert torch.isfinite(X_fast).all()
    torch.testing.assert_close(X_fast, X_ref, rtol=0, atol=1e-11 * amplitude)
    assert abs(its_fast - its_ref) <= 0.03 * its_ref
    assert set(statuses) == ({1} if amplitude > 1 else {0})
