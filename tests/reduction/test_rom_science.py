"""The ROM constructions of the library that the experiment kit composes: POD of trajectories
(``reduction.pod_projection``), operator inference on a basis (``reduction.opinf_rom``,
``problems.learned_rom``) and the energy-preserving ROM (``problems.energy_preserving_rom``),
each against an independent property: E-orthonormality and optimality (the projection error
is the sum of the discarded eigenvalues of the snapshot correlation), exact recovery of
known operators from noise-free data, and xᵀ S G_r(x, x) = 0."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.reduction.opinf import QuadraticOperators, simulate_backward_euler

EPS = np.finfo(np.float64).eps


def _mass(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    L = np.eye(n) + 0.3 * np.tril(rng.standard_normal((n, n)), -1)
    return L @ L.T


@pytest.mark.parametrize("method", ["svd", "snapshots"])
def test_pod_projection_is_E_orthonormal_and_optimal(method):
    n, T, steps, r = 12, 3, 9, 4
    rng = np.random.default_rng(0)
    X = rng.standard_normal((T, steps, n)) @ np.diag(np.logspace(0, -3, n))
    E = _mass(n, 1)
    proj = ti.reduction.pod_projection(torch.as_tensor(X), r, E=E, method=method)
    V, W = proj.V, proj.W
    assert V.shape == W.shape == (n, r)
    # Vᵀ E V = I to rounding: c n eps κ(E), c = 10
    kappa = np.linalg.cond(E)
    assert np.abs(V.T @ E @ V - np.eye(r)).max() <= 10 * n * EPS * kappa
    np.testing.assert_allclose(W, E @ V, rtol=0, atol=10 * n * EPS * np.abs(E @ V).max())
    # optimality: Σ_j ||x_j − V Vᵀ E x_j||²_E = Σ_{i>r} λ_i, λ the eigenvalues of Xᵀ E X
    snaps = X.reshape(-1, n).T
    residual = snaps - V @ (W.T @ snaps)
    error = np.einsum("ij,ik,kj->", residual, E, residual)
    eigenvalues = np.sort(np.linalg.eigvalsh(snaps.T @ E @ snaps))[::-1]
    total = eigenvalues.sum()
    # both sides are sums of k terms of size <= total, each with relative rounding ~ n eps;
    # the method of snapshots squares the conditioning of the modes (its tail is relative to
    # sqrt(eps) s_1, module pod), the tail here is >= 1e-6 of the total
    tolerance = 100 * snaps.shape[1] * n * EPS * total * (1.0 if method == "svd" else 1e3)
    assert abs(error - eigenvalues[r:].sum()) <= tolerance


def _known_rom(r: int = 3, m: int = 2):
    rng = np.random.default_rng(4)
    A = -np.eye(r) + 0.2 * rng.standard_normal((r, r))
    G3 = 0.1 * rng.standard_normal((r, r, r))
    G3 = 0.5 * (G3 + G3.transpose(0, 2, 1))  # the fit learns the symmetric part
    B = rng.standard_normal((r, m))
    return QuadraticOperators(A, G3, B)


def test_opinf_rom_recovers_known_operators():
    ops, n, dt, N = _known_rom(), 9, 0.01, 60
    r, m = ops.B.shape
    V = np.linalg.qr(np.random.default_rng(5).standard_normal((n, r)))[0]
    rng = np.random.default_rng(6)
    U = rng.standard_normal((4, N, m))
    Xr = np.stack([simulate_backward_euler(ops, rng.standard_normal(r), u, dt, tol=1e-15)
                   for u in U])
    assert np.isfinite(Xr).all()
    X = Xr @ V.T  # full states in the span of V (n = 9)
    samples = ti.reduction.trajectory_samples(X, U, dt)
    fit = ti.reduction.opinf_rom(samples, V, (X[0], U[0], dt), grid=[0.0])
    # noise-free data: the least-squares operators are exact up to the Newton residual
    # (~ eps per step) amplified by the data matrix's condition number
    D = ti.reduction.opinf.data_matrix(samples[0] @ V, samples[2])
    tolerance = 100 * EPS * np.linalg.cond(D) / dt
    for name in ("A", "G3", "B"):
        learned, true = getattr(fit.operators, name), getattr(ops, name)
        assert np.abs(learned - true).max() <= tolerance * max(1.0, np.abs(true).max()), name
    assert fit.diagnosis is None and fit.scores[0.0] < 1e-8
    # the torch ROM of those operators has their right-hand side
    system = ti.systems.QuadraticSystem(torch.zeros(n, n), torch.zeros(n, n * n),
                                        torch.zeros(n, m), torch.eye(n))
    projection = ti.reduction.Projection(V, V, np.ones(n), "pod")
    rom = ti.problems.learned_rom(system, fit.operators, projection)
    x, u = rng.standard_normal((5, r)), rng.standard_normal((5, m))
    np.testing.assert_allclose(rom(torch.as_tensor(x), torch.as_tensor(u)).numpy(),
                               fit.operators.rhs(x, u), rtol=1e-13, atol=1e-13)


def test_energy_preserving_rom_conserves_its_energy():
    fom = ti.problems.burgers(n=31, horizon=10)
    proj = ti.problems.balance(fom, order=5)
    rom = ti.problems.energy_preserving_rom(fom.system, proj)
    plain = fom.system.project(proj)
    assert torch.equal(rom.A, plain.A) and torch.equal(rom.B, plain.B)
    S = ti.reduction.energy_weight(proj)
    sigma = proj.singular_values[:5]
    np.testing.assert_allclose(np.diag(S), np.where(np.isfinite(sigma), 1 / sigma, 1.0))
    G3 = rom.G.dense().numpy()
    x = np.random.default_rng(7).standard_normal((20, 5))
    rate = ti.reduction.energy_rate(G3, x, S)
    # a cubic form of r³ terms of size |S| |G3| |x|³ each: rounding c r³ eps of that, c = 10
    scale = np.abs(S).max() * np.abs(G3).max() * (np.abs(x).max(-1) ** 3)
    assert (np.abs(rate) <= 10 * 5**3 * EPS * scale).all()
    # the plain Petrov–Galerkin ROM does not conserve it: the test can fail
    assert np.abs(ti.reduction.energy_rate(plain.G.dense().numpy(), x, S)).max() > 1e3 * (
        10 * 5**3 * EPS * scale.max())
