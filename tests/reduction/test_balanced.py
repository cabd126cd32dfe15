"""BT and LQG-BT: balancing, bounds, full-order exactness, robustness, and input checks."""

import warnings

import numpy as np
import pytest
import scipy.linalg
import torch

from tests.reduction.lti_helpers import (
    assert_hankel_values,
    freqresp,
    hinf_on_grid,
    lqg_rtol,
    periodic_diffusion,
    random_stable,
)
from torch_ilqr.reduction import (
    Projection,
    ReductionWarning,
    balanced_truncation,
    hankel_singular_values,
    lqg_balanced_truncation,
    lqg_characteristic_values,
)

SIZES = [(6, 1, 1), (15, 2, 3), (40, 4, 2)]
OMEGAS = np.array([0.0, 0.01, 0.3, 1.0, 7.0, 100.0])


def lqg_riccati_reference(A, B, C, R):
    """Filter and control Riccati solutions from SciPy's Schur-vector solver."""
    P = scipy.linalg.solve_continuous_are(A.T, C.T, B @ B.T, np.eye(C.shape[0]))
    Q = scipy.linalg.solve_continuous_are(A, B, C.T @ C, R)
    return P, Q


def reduce_bt(A, B, C, order, **kw):
    return balanced_truncation(A, B, C, order, **kw)


def reduce_lqgbt(A, B, C, order, **kw):
    R = np.diag(np.linspace(1.0, 3.0, np.shape(B)[1]))
    return lqg_balanced_truncation(A, B, C, order, R=R, **kw)


REDUCTIONS = {"bt": reduce_bt, "lqgbt": reduce_lqgbt}


def reduced_balancing_matrices(kind, Ar, Br, Cr, m):
    """The ROM's own pair of Gramians (BT) or Riccati solutions (LQG-BT), from SciPy."""
    if kind == "bt":
        P = scipy.linalg.solve_continuous_lyapunov(Ar, -Br @ Br.T)
        Q = scipy.linalg.solve_continuous_lyapunov(Ar.T, -Cr.T @ Cr)
        return P, Q
    return lqg_riccati_reference(Ar, Br, Cr, np.diag(np.linspace(1.0, 3.0, m)))


@pytest.mark.parametrize("kind", REDUCTIONS)
@pytest.mark.parametrize("n, m, p", SIZES)
def test_reduced_system_is_balanced(kind, n, m, p):
    A, B, C = random_stable(n, m, p, seed=10 + n)
    r = n // 2
    proj = REDUCTIONS[kind](A, B, C, r)
    assert isinstance(proj, Projection) and proj.kind == kind and proj.order == r
    assert proj.V.shape == proj.W.shape == (n, r)
    np.testing.assert_allclose(proj.W.T @ proj.V, np.eye(r), rtol=0, atol=1e-10)
    s = proj.singular_values
    assert s.shape == (n,) and np.all(np.diff(s) <= 0) and s[-1] >= 0
    P, Q = reduced_balancing_matrices(kind, *proj.reduce(A, B, C), m)
    # equal, diagonal, = the leading values: entrywise to 1e-8 sigma_1, and each diagonal entry
    # with sigma_i >= 1e-3 sigma_1 to 1e-8 relative (smaller ones are rounding-limited)
    big = s[:r] >= 1e-3 * s[0]
    for X in (P, Q):
        np.testing.assert_allclose(X, np.diag(s[:r]), rtol=0, atol=1e-8 * s[0])
        np.testing.assert_allclose(np.diag(X)[big], s[:r][big], rtol=1e-8)


@pytest.mark.parametrize("kind", REDUCTIONS)
@pytest.mark.parametrize("n, m, p", SIZES)
def test_full_order_reproduces_transfer_function(kind, n, m, p):
    A, B, C = random_stable(n, m, p, seed=20 + n)
    with warnings.catch_warnings():  # r = n may exceed the numerical rank: capped, still exact
        warnings.simplefilter("ignore", ReductionWarning)
        proj = REDUCTIONS[kind](A, B, C, n)
    assert proj.order == proj.max_order
    G, Gr = freqresp(A, B, C, OMEGAS), freqresp(*proj.reduce(A, B, C), OMEGAS)
    np.testing.assert_allclose(Gr, G, rtol=0, atol=1e-8 * np.abs(G).max())


@pytest.mark.parametrize("n, m, p", SIZES)
def test_hankel_values_match_scipy(n, m, p):
    A, B, C = random_stable(n, m, p, seed=30 + n)
    # each value to the accuracy the Gramians allow (``hankel_rtol``: 2e-14 to 3e-5 relative
    # here, tighter than the former flat 1e-8 for the leading values)
    assert_hankel_values(hankel_singular_values(A, B, C), A, B, C)


@pytest.mark.parametrize("n, m, p", SIZES)
@pytest.mark.parametrize("shift", [0.3, -0.3])  # stable; unstable but stabilizable
def test_lqg_values_match_scipy_riccati(n, m, p, shift):
    A, B, C = random_stable(n, m, p, seed=40 + n, margin=shift)
    R = np.diag(np.linspace(1.0, 3.0, m))
    P, Q = lqg_riccati_reference(A, B, C, R)
    ref = np.sort(np.sqrt(np.abs(np.linalg.eigvals(P @ Q))))[::-1]
    mu = lqg_characteristic_values(A, B, C, R)
    # each value to the accuracy the Riccati solutions allow (``lqg_rtol``: 2e-13 to 8e-6
    # for the leading values here; the former flat 1e-8 was below it for a value 1e-4 mu_1
    # on another BLAS), the squares to an absolute ~ eps ||P|| ||Q||
    np.testing.assert_array_less(np.abs(mu - ref) / ref, lqg_rtol(A, B, C, R, P, Q, ref))
    np.testing.assert_allclose(mu**2, ref**2, rtol=0, atol=1e-10 * ref[0] ** 2)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("r", [1, 3, 6])
def test_bt_bound_and_hankel_lower_bound(seed, r):
    full = random_stable(14, 2, 2, seed=seed)
    proj = balanced_truncation(*full, r)
    err = hinf_on_grid(full, proj.reduce(*full), np.concatenate([[0.0], np.logspace(-3, 3, 3000)]))
    assert err <= proj.error_bound(r) * (1 + 1e-8)
    assert err >= proj.singular_values[r] * (1 - 1e-2)  # sigma_{r+1}, with grid slack


def test_error_bounds_follow_their_formulas():
    stable = random_stable(10, 2, 2, seed=5)
    bt, lqg = balanced_truncation(*stable, 3), lqg_balanced_truncation(*stable, 3)
    s = bt.singular_values
    assert bt.error_bound() == pytest.approx(2 * s[3:].sum(), rel=1e-14)
    s = lqg.singular_values[4:]
    assert lqg.error_bound(4) == pytest.approx(2 * (s / np.sqrt(1 + s**2)).sum(), rel=1e-14)
    assert bt.error_bound(10) == 0.0


@pytest.mark.parametrize("kind", REDUCTIONS)
def test_truncate_equals_direct_call(kind):
    A, B, C = random_stable(20, 2, 2, seed=7)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ReductionWarning)
        full = REDUCTIONS[kind](A, B, C, 20)
    small = REDUCTIONS[kind](A, B, C, 2)
    for r in (1, 3, 9):
        direct, cheap = REDUCTIONS[kind](A, B, C, r), (full if r == 9 else small).truncate(r)
        assert cheap.order == r
        np.testing.assert_allclose(cheap.V, direct.V, rtol=0, atol=1e-10 * np.abs(direct.V).max())
        np.testing.assert_allclose(cheap.W, direct.W, rtol=0, atol=1e-10 * np.abs(direct.W).max())


def test_torch_and_list_inputs():
    A, B, C = random_stable(8, 2, 1, seed=8)
    copies = [M.copy() for M in (A, B, C)]
    ref = balanced_truncation(A, B, C, 3)
    for M, M0 in zip((A, B, C), copies, strict=True):
        np.testing.assert_array_equal(M, M0)  # inputs not mutated
    tt = balanced_truncation(*(torch.tensor(M, requires_grad=True) for M in (A, B, C)), 3)
    ll = lqg_balanced_truncation(A.tolist(), B.tolist(), C.tolist(), 3, R=torch.eye(2))
    np.testing.assert_array_equal(tt.V, ref.V)
    assert ll.V.dtype == np.float64 and ll.order == 3


# --- robustness -----------------------------------------------------------------------------


def test_semidefinite_gramian_caps_order_with_warning():
    # B reaches only a 2-dimensional invariant subspace of A: rank(P) = 2, Cholesky would fail
    A = np.diag([-1.0, -2.0, -3.0, -4.0, -5.0])
    B = np.array([[1.0, 1.0, 0, 0, 0]]).T
    C = np.ones((1, 5))
    with pytest.warns(ReductionWarning, match="numerical rank 2"):
        proj = balanced_truncation(A, B, C, 4)
    assert proj.order == 2 and proj.max_order == 2 and proj.gramian_ranks[0] == 2
    np.testing.assert_allclose(proj.W.T @ proj.V, np.eye(2), rtol=0, atol=1e-12)
    np.testing.assert_allclose(proj.singular_values[2:], 0.0, atol=0)
    # order 2 is exact: the rest is uncontrollable
    G = freqresp(A, B, C, OMEGAS)
    np.testing.assert_allclose(freqresp(*proj.reduce(A, B, C), OMEGAS), G, atol=1e-12)


def test_marginal_mode_kept_exactly():
    """Integrator (+) stable system: the ROM holds the integrator exactly, then the BT of the
    stable part, whose Hankel singular values are those of the stable subsystem."""
    As, Bs, Cs = random_stable(10, 2, 2, seed=9)
    b0, c0 = np.array([[1.0, -0.5]]), np.array([[0.7], [2.0]])
    A = scipy.linalg.block_diag(0.0, As)
    B, C = np.vstack([b0, Bs]), np.hstack([c0, Cs])
    rng = np.random.default_rng(0)
    T = np.eye(11) + 0.3 * rng.standard_normal((11, 11))  # hide the block structure
    A, B, C = np.linalg.solve(T, A @ T), np.linalg.solve(T, B), C @ T
    proj = balanced_truncation(A, B, C, 4)
    assert proj.num_exact == 1 and np.allclose(proj.exact_eigenvalues, 0.0, atol=1e-12)
    s = proj.singular_values
    assert s[0] == np.inf and np.isfinite(s[1:]).all()
    # every value to the accuracy the Gramians allow (``hankel_rtol``: n kappa_L eps ||P|| ||Q||
    # / sigma_i^2 relative; 2e-13 for sigma_1, 7e-7 for sigma_7 = 5e-4 sigma_1): the reference
    # and the ROM's values are computed in coordinates (T and a Schur basis) that differ
    assert_hankel_values(s[1:], As, Bs, Cs)
    Ar, Br, Cr = proj.reduce(A, B, C)
    assert np.abs(np.linalg.eigvals(Ar)).min() < 1e-12  # the integrator, exactly
    stable = balanced_truncation(As, Bs, Cs, 3)
    w = OMEGAS[1:]  # G has a pole at 0
    expected = (c0 @ b0)[None] / (1j * w[:, None, None]) + freqresp(*stable.reduce(As, Bs, Cs), w)
    np.testing.assert_allclose(freqresp(Ar, Br, Cr, w), expected, rtol=1e-9)
    assert proj.error_bound() == pytest.approx(stable.error_bound(), rel=1e-9)


def test_periodic_diffusion_mean_mode_then_pairs():
    """As thesis Fig. 4.3: one unpaired leading value (the mean mode), then pairs (sin/cos of
    one wave number), for BT and LQG-BT alike."""
    A, B, C = periodic_diffusion(30, 5)
    proj = balanced_truncation(A, B, C, 5)
    s = proj.singular_values
    assert proj.num_exact == 1 and s[0] == np.inf and s[1] < np.inf
    mean = proj.V[:, 0] / proj.V[0, 0]
    np.testing.assert_allclose(mean, np.ones(30), atol=1e-10)  # the constant mode
    lqg = lqg_characteristic_values(A, B, C)
    for values in (s, lqg):
        np.testing.assert_allclose(values[1:11:2], values[2:12:2], rtol=1e-8)
        assert np.all(values[2:11:2] / values[3:12:2] > 1.1)  # distinct pairs


def test_all_modes_marginal():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])  # double integrator, a Jordan block
    B, C = np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])
    proj = balanced_truncation(A, B, C, 2)
    assert proj.num_exact == 2 and np.all(proj.singular_values == np.inf)
    np.testing.assert_allclose(proj.W.T @ proj.V, np.eye(2), atol=1e-14)
    w = OMEGAS[1:]
    np.testing.assert_allclose(freqresp(*proj.reduce(A, B, C), w), freqresp(A, B, C, w), rtol=1e-12)
    assert proj.error_bound() == 0.0 and proj.error_bound(1) == np.inf


def test_unstable_modes_kept_exactly_with_warning():
    As, Bs, Cs = random_stable(8, 1, 2, seed=11)
    Au = np.array([[0.5, 2.0], [-2.0, 0.5]])  # unstable pair 0.5 +- 2i
    A = scipy.linalg.block_diag(Au, As)
    B = np.vstack([np.ones((2, 1)), Bs])
    C = np.hstack([np.ones((2, 2)), Cs])
    with pytest.warns(ReductionWarning, match="unstable eigenvalue"):
        proj = balanced_truncation(A, B, C, 4)
    assert proj.num_exact == 2 and np.all(proj.singular_values[:2] == np.inf)
    np.testing.assert_allclose(np.sort_complex(proj.exact_eigenvalues), [0.5 - 2j, 0.5 + 2j])
    Ar, Br, Cr = proj.reduce(A, B, C)
    ev = np.linalg.eigvals(Ar)
    assert np.min(np.abs(ev - (0.5 + 2j))) < 1e-10 and np.min(np.abs(ev - (0.5 - 2j))) < 1e-10
    stable = balanced_truncation(As, Bs, Cs, 2)
    expected = freqresp(Au, B[:2], C[:, :2], OMEGAS) + freqresp(*stable.reduce(As, Bs, Cs), OMEGAS)
    np.testing.assert_allclose(freqresp(Ar, Br, Cr, OMEGAS), expected, rtol=1e-9)
    with pytest.raises(ValueError, match="num_exact = 2"):
        proj.truncate(1)


@pytest.mark.parametrize("system", ["unstable", "marginal"])
def test_lqgbt_needs_no_special_treatment(system):
    if system == "unstable":
        A, B, C = random_stable(16, 2, 2, seed=12, margin=-0.2)
        assert np.linalg.eigvals(A).real.max() > 0
    else:
        A, B, C = periodic_diffusion(24, 3)
    R = np.eye(B.shape[1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        proj = lqg_balanced_truncation(A, B, C, 5)
    assert proj.num_exact == 0 and np.isfinite(proj.singular_values).all()
    P, Q = lqg_riccati_reference(A, B, C, R)
    ref = np.sort(np.sqrt(np.abs(np.linalg.eigvals(P @ Q))))[::-1]
    np.testing.assert_allclose(proj.singular_values[:5], ref[:5], rtol=1e-8)
    Pr, Qr = lqg_riccati_reference(*proj.reduce(A, B, C), R)
    np.testing.assert_allclose(Pr, np.diag(ref[:5]), rtol=0, atol=1e-8 * ref[0])
    np.testing.assert_allclose(Qr, np.diag(ref[:5]), rtol=0, atol=1e-8 * ref[0])


def test_lqgbt_not_stabilizable():
    A = np.diag([1.0, -1.0, -2.0])
    B = np.array([[0.0, 1.0, 1.0]]).T  # the unstable mode is not reachable
    with pytest.raises(ValueError, match="stabilizable"):
        lqg_balanced_truncation(A, B, np.ones((1, 3)), 2)


def test_zero_input_matrix():
    A, _, C = random_stable(5, 1, 1, seed=13)
    with pytest.raises(ValueError, match="no controllable and observable part"):
        balanced_truncation(A, np.zeros((5, 1)), C, 2)


# --- bad inputs -----------------------------------------------------------------------------

A5, B5, C5 = random_stable(5, 2, 3, seed=14)
BAD_INPUTS = [
    (dict(A=A5[:, :4]), r"A must be a non-empty square matrix \(n, n\), got shape \(5, 4\)"),
    (dict(A=A5[0]), r"A must be a 2-D matrix, got shape \(5,\)"),
    (dict(B=B5[:4]), r"B must have shape \(5, m\) with m >= 1, got \(4, 2\)"),
    (dict(C=C5[:, :4]), r"C must have shape \(p, 5\) with p >= 1, got \(3, 4\)"),
    (dict(B=np.where(B5 > 0, np.nan, B5)), "B must be finite"),
    (dict(A=np.full((5, 5), np.inf)), "A must be finite"),
    (dict(C="abc"), "C must be a real array-like"),
    (dict(B=B5 + 1j), "B must be a real array-like"),
    (dict(order=0), r"order must satisfy 1 <= order <= n = 5, got 0"),
    (dict(order=6), r"order must satisfy 1 <= order <= n = 5, got 6"),
    (dict(order=2.0), "order must be an integer"),
    (dict(order=True), "order must be an integer"),
    (dict(rank_tol=-1.0), "rank_tol must be a finite number > 0, got -1.0"),
]
BAD_R = [
    (np.eye(3), r"R must have shape \(2, 2\), got \(3, 3\)"),
    (np.diag([1.0, -1.0]), "R must be symmetric positive definite"),
    (np.array([[1.0, 0.5], [0.0, 1.0]]), "R must be symmetric"),
    (np.array([[np.nan, 0.0], [0.0, 1.0]]), "R must be finite"),
]


@pytest.mark.parametrize("kind", REDUCTIONS)
@pytest.mark.parametrize("bad, message", BAD_INPUTS)
def test_bad_inputs(kind, bad, message):
    args = dict(A=A5, B=B5, C=C5, order=2) | bad
    with pytest.raises(ValueError, match=message):
        REDUCTIONS[kind](**args)


@pytest.mark.parametrize("tol", [0.0, np.inf, "small"])
def test_bad_stability_tol(tol):
    with pytest.raises(ValueError, match="stability_tol must be"):
        balanced_truncation(A5, B5, C5, 2, stability_tol=tol)


@pytest.mark.parametrize("R, message", BAD_R)
def test_bad_cost_weight(R, message):
    with pytest.raises(ValueError, match=message):
        lqg_balanced_truncation(A5, B5, C5, 2, R=R)
