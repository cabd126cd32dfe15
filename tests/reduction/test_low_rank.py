"""Low-rank LR-ADI / RADI solvers and low-rank (LQG-)BT, against SciPy and the dense path.

Tolerances: LR-ADI / RADI run at tol = 1e-10 (relative residual 2-norm); Gramians then agree with
SciPy's dense solutions to ~1e-8 relative (the error is residual / gap of the spectrum), Hankel
and LQG values with the dense path's to 1e-6 (the brief; we see ~1e-10).
"""

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from torch_ilqr.reduction import (
    ReductionWarning,
    balanced_truncation,
    lqg_balanced_truncation,
    shifted_solves,
)
from torch_ilqr.reduction.large_scale import (
    low_rank_balanced_truncation,
    low_rank_lqg_balanced_truncation,
)
from torch_ilqr.reduction.low_rank import (
    _ShiftedSolver,
    compress_columns,
    gramian_factors_lr_adi,
    lyapunov_lr_adi,
    lyapunov_residual_norm,
    riccati_lr_radi,
    riccati_residual_norm,
)
from torch_ilqr.systems.burgers import galerkin_inputs, mass_stiffness

TOL = 1e-10
EPS_VISC = 5e-4
OMEGAS = np.array([0.01, 0.1, 1.0, 10.0, 100.0])


def random_pencil(n: int, seed: int):
    """Sparse stable pencil (A, E): E SPD tridiagonal, A = S - D with S skew (complex
    eigenvalues) and D SPD diagonal, so ``Re(v^H A v) < 0`` and every eigenvalue is stable."""
    rng = np.random.default_rng(seed)
    upper = scipy.sparse.random(n, n, density=4.0 / n, random_state=rng, format="csr")
    S = 3.0 * (upper - upper.T)
    A = scipy.sparse.csc_array(S - scipy.sparse.diags(rng.uniform(0.5, 20.0, n)))
    off = 0.2 * np.ones(n - 1)
    E = scipy.sparse.csc_array(scipy.sparse.diags([off, rng.uniform(1.0, 2.0, n), off], [-1, 0, 1]))
    return A, E, rng.standard_normal((n, 3)), rng.standard_normal((2, n))


def explicit(A, E, B):
    """Dense (E^-1 A, E^-1 B)."""
    Ed = E.toarray()
    return np.linalg.solve(Ed, A.toarray()), np.linalg.solve(Ed, B)


def burgers(n: int, p: int = 5, m: int = 5):
    """Sparse Burgers pencil: E = M, A = -eps K; B = Galerkin inputs, C = interval averages."""
    M, K = mass_stiffness(n)
    C = p * galerkin_inputs(n, p).T  # C_ij = (integral of phi_i over interval j) / |interval|
    return (scipy.sparse.csc_array(-EPS_VISC * K), scipy.sparse.csc_array(M),
            galerkin_inputs(n, m), C)


def transfer(A, E, B, C, omegas):
    """(K, p, m): C (i w E - A)^-1 B by sparse solves."""
    return np.array([C @ scipy.sparse.linalg.spsolve((1j * w * E - A).tocsc(), B) for w in omegas])


def rom_transfer(Ar, Br, Cr, omegas):
    r = Ar.shape[0]
    return np.array([Cr @ np.linalg.solve(1j * w * np.eye(r) - Ar, Br) for w in omegas])


def rel(X, Y):
    return np.linalg.norm(X - Y) / np.linalg.norm(Y)


# --- LR-ADI ---------------------------------------------------------------------------------


@pytest.mark.parametrize("transpose", [False, True])
def test_lr_adi_matches_scipy_on_random_pencil(transpose):
    A, E, B, C = random_pencil(200, seed=1)
    rhs = C.T if transpose else B
    f = lyapunov_lr_adi(A, rhs, E=E, transpose=transpose, tol=TOL)
    assert f.converged and f.residual_norms[-1] <= TOL
    assert np.iscomplex(f.shifts).any() and np.isrealobj(f.Z)  # the double step was exercised
    residual = lyapunov_residual_norm(A, E, f.Z, rhs, transpose=transpose)
    assert residual <= 2 * TOL  # compression at 1e-8 changes X by ~1e-16 relative
    Ai, Bi = explicit(A, E, B)
    if transpose:  # A^T Q E + E^T Q A + C^T C = 0  <=>  Q = E^-T Q_d E^-1 of the explicit system
        Qd = scipy.linalg.solve_continuous_lyapunov(Ai.T, -C.T @ C)
        Ed = E.toarray()
        X = np.linalg.solve(Ed.T, np.linalg.solve(Ed.T, Qd).T)
    else:
        X = scipy.linalg.solve_continuous_lyapunov(Ai, -Bi @ Bi.T)
    assert rel(f.Z @ f.Z.T, X) < 1e-8


def test_matrix_free_residual_equals_dense_residual():
    A, E, B, _ = random_pencil(200, seed=2)
    f = lyapunov_lr_adi(A, B, E=E, tol=1e-6, compress_tol=None)  # a residual well above rounding
    X, Ad, Ed = f.Z @ f.Z.T, A.toarray(), E.toarray()
    dense = np.linalg.norm(Ad @ X @ Ed.T + Ed @ X @ Ad.T + B @ B.T, 2) / np.linalg.norm(B.T @ B, 2)
    assert 1e-9 < dense <= 1e-6
    assert lyapunov_residual_norm(A, E, f.Z, B) == pytest.approx(dense, rel=1e-6)
    assert f.residual_norms[-1] == pytest.approx(dense, rel=1e-6)  # residual = W W^T


def test_lr_adi_burgers_mass_matrix_with_deflated_mean_mode():
    """E = M, A = -eps K (eigenvalue 0, eigenvector ones on both sides): the deflated solve gives
    the Gramian of the stable part, here compared with SciPy on A_d - alpha (I - Pi_r), which
    moves only the zero eigenvalue to -alpha (the stable part's Gramian does not depend on it)."""
    n = 300
    A, M, B, _ = burgers(n)
    ones = np.ones((n, 1))
    f = lyapunov_lr_adi(A, B, E=M, tol=TOL, deflation=(ones, ones))
    assert f.converged
    assert np.abs(ones.T @ (M @ f.Z)).max() < 1e-12 * np.abs(f.Z).max()  # in range(Pi_r)
    Ad, Bd = explicit(A, M, B)
    Md = M.toarray()
    spectral = ones @ (ones.T @ Md) / (ones.T @ Md @ ones)  # I - Pi_r
    Bs = Bd - spectral @ Bd
    X = scipy.linalg.solve_continuous_lyapunov(Ad - 1.0 * spectral, -Bs @ Bs.T)
    assert rel(f.Z @ f.Z.T, X) < 1e-8


def test_lr_adi_without_deflation_warns_on_marginal_pencil():
    A, M, B, _ = burgers(200)
    with pytest.warns(ReductionWarning, match="did not reach tol"):
        f = lyapunov_lr_adi(A, B, E=M, max_iter=15)
    assert not f.converged and f.iterations == 15


def test_lockstep_pair_equals_single_solves():
    A, E, B, C = random_pencil(150, seed=3)
    P, Q = gramian_factors_lr_adi(A, B, C, E=E)
    P1 = lyapunov_lr_adi(A, B, E=E)
    Q1 = lyapunov_lr_adi(A, C.T, E=E, transpose=True)
    assert P.converged and Q.converged
    assert rel(P.Z @ P.Z.T, P1.Z @ P1.Z.T) < 1e-8 and rel(Q.Z @ Q.Z.T, Q1.Z @ Q1.Z.T) < 1e-8


def test_compress_columns():
    rng = np.random.default_rng(4)
    Z = rng.standard_normal((300, 5)) @ rng.standard_normal((5, 40))  # rank 5
    Zc = compress_columns(Z, 1e-8)
    assert Zc.shape == (300, 5)
    assert rel(Zc @ Zc.T, Z @ Z.T) < 1e-12
    norms = np.linalg.norm(Zc, axis=0)
    assert np.all(np.diff(norms) <= 0)


# --- RADI -----------------------------------------------------------------------------------


@pytest.mark.parametrize("transpose", [False, True])
def test_radi_matches_scipy_care(transpose):
    A, E, B, C = random_pencil(200, seed=5)
    R = np.diag([1.0, 2.0, 0.5]) if transpose else np.diag([0.5, 3.0])
    f = riccati_lr_radi(A, B, C, E=E, R=R, transpose=transpose, tol=TOL)
    assert f.converged and f.residual_norms[-1] <= TOL
    assert np.iscomplex(f.shifts).any() and np.isrealobj(f.Z)  # complex pairs were exercised
    assert riccati_residual_norm(A, B, C, f.Z, E=E, R=R, transpose=transpose) <= 2 * TOL
    Ai, Bi = explicit(A, E, B)
    Ed = E.toarray()
    if transpose:
        Qd = scipy.linalg.solve_continuous_are(Ai, Bi, C.T @ C, R)
        X = np.linalg.solve(Ed.T, np.linalg.solve(Ed.T, Qd).T)  # E^-T Q_d E^-1
    else:
        X = scipy.linalg.solve_continuous_are(Ai.T, C.T, Bi @ Bi.T, R)
    assert rel(f.Z @ f.Z.T, X) < 1e-8


def test_radi_stabilizing_for_marginal_burgers():
    """The mean mode (eigenvalue 0) is controllable and observable: the closed loop
    E^-1 (A - B R^-1 B^T X E) is stable, and X matches SciPy's stabilizing solution."""
    A, M, B, C = burgers(200)
    f = riccati_lr_radi(A, B, C, E=M, transpose=True)
    assert riccati_residual_norm(A, B, C, f.Z, E=M, transpose=True) <= 2 * TOL
    Ad, Bd = explicit(A, M, B)
    Md = M.toarray()
    Qd = Md.T @ f.Z @ f.Z.T @ Md  # the explicit system's solution
    closed = Ad - Bd @ Bd.T @ Qd
    assert np.linalg.eigvals(closed).real.max() < -1e-3
    ref = scipy.linalg.solve_continuous_are(Ad, Bd, C.T @ C, np.eye(B.shape[1]))
    assert rel(Qd, ref) < 1e-8


def test_radi_not_stabilizable_raises():
    A, M, B, C = burgers(200)
    B0 = B - np.ones((200, 1)) * B.mean(axis=0)  # ones^T B0 = 0: the mean mode is unreachable
    with pytest.raises(ValueError, match="RADI|stabiliz"):
        riccati_lr_radi(A, B0, C, E=M, transpose=True, max_iter=60)
    with pytest.raises(ValueError, match=r"\(A, B\) is not stabilizable"):
        low_rank_lqg_balanced_truncation(A, B0, C, 4, E=M)


# --- low-rank BT / LQG-BT on Burgers -----------------------------------------------------------

N_BURGERS = 400


@pytest.fixture(scope="module")
def burgers_reductions():
    A, M, B, C = burgers(N_BURGERS)
    Ad, Bd = explicit(A, M, B)
    return dict(
        system=(A, M, B, C), explicit=(Ad, Bd, C),
        lr_bt=low_rank_balanced_truncation(A, B, C, 5, E=M),
        dense_bt=balanced_truncation(Ad, Bd, C, 5),
        lr_lqg=low_rank_lqg_balanced_truncation(A, B, C, 5, E=M),
        dense_lqg=lqg_balanced_truncation(Ad, Bd, C, 5),
    )


def test_bt_values_match_dense(burgers_reductions):
    lr, dense = burgers_reductions["lr_bt"], burgers_reductions["dense_bt"]
    assert lr.kind == "bt" and lr.num_exact == dense.num_exact == 1
    assert lr.singular_values[0] == np.inf and np.isfinite(lr.singular_values[1:]).all()
    np.testing.assert_allclose(lr.singular_values[1:11], dense.singular_values[1:11], rtol=1e-6)
    assert lr.singular_values.size == 1 + min(lr.gramian_ranks)  # computed values only
    np.testing.assert_allclose(lr.exact_eigenvalues, 0.0, atol=1e-10)


def test_bt_rom_within_bound_and_equal_to_dense_rom(burgers_reductions):
    A, M, B, C = burgers_reductions["system"]
    lr, dense = burgers_reductions["lr_bt"], burgers_reductions["dense_bt"]
    np.testing.assert_allclose(lr.W.T @ (M @ lr.V), np.eye(5), atol=1e-12)
    G = transfer(A, M, B, C, OMEGAS)
    for r in (3, 5, 9):
        proj = lr.truncate(r)
        Gr = rom_transfer(*proj.reduce(A, B, C), OMEGAS)
        err = np.linalg.svd(G - Gr, compute_uv=False)[:, 0].max()
        assert err <= proj.error_bound() * (1 + 1e-6)
    Gd = rom_transfer(*dense.reduce(*burgers_reductions["explicit"]), OMEGAS)
    Gl = rom_transfer(*lr.reduce(A, B, C), OMEGAS)
    assert rel(Gl, Gd) < 1e-6  # r = 5 splits no pair: the ROM transfer function is unique


def test_explicit_projection_reduces_the_dense_explicit_model(burgers_reductions):
    A, M, B, C = burgers_reductions["system"]
    lr = burgers_reductions["lr_bt"]
    ex = lr.explicit()
    assert ex.E is None
    np.testing.assert_allclose(ex.W.T @ ex.V, np.eye(5), atol=1e-12)
    for X, Y in zip(ex.reduce(*burgers_reductions["explicit"]), lr.reduce(A, B, C), strict=True):
        np.testing.assert_allclose(X, Y, rtol=0, atol=1e-9 * np.abs(Y).max())
    np.testing.assert_allclose(ex.truncate(3).W, lr.truncate(3).explicit().W, atol=1e-10)


def test_mean_mode_kept_exactly(burgers_reductions):
    A, M, B, C = burgers_reductions["system"]
    lr = burgers_reductions["lr_bt"]
    Q = np.linalg.qr(lr.V)[0]
    ones = np.ones(N_BURGERS) / np.sqrt(N_BURGERS)
    assert np.linalg.norm(ones - Q @ (Q.T @ ones)) < 1e-12
    Ar = lr.reduce(A, B, C)[0]
    assert np.abs(np.linalg.eigvals(Ar)).min() <= 1e-12 * np.abs(Ar).max()


def test_truncate_equals_direct_call_and_caps_order(burgers_reductions):
    A, M, B, C = burgers_reductions["system"]
    direct = burgers_reductions["lr_bt"]  # order 5
    truncated = low_rank_balanced_truncation(A, B, C, 9, E=M).truncate(5)
    # columns of a pair of equal values are not unique, the oblique projector V W^T E is
    np.testing.assert_allclose(truncated.V @ truncated.W.T, direct.V @ direct.W.T, atol=1e-8)
    three = direct.truncate(3)
    np.testing.assert_allclose(three.W.T @ (M @ three.V), np.eye(3), atol=1e-12)
    with pytest.warns(ReductionWarning, match="exceeds the numerical rank"):
        capped = low_rank_balanced_truncation(A, B, C, 300, E=M)
    assert capped.order == capped.max_order < 300


def test_lqgbt_values_match_dense(burgers_reductions):
    lr, dense = burgers_reductions["lr_lqg"], burgers_reductions["dense_lqg"]
    assert lr.kind == "lqgbt" and lr.num_exact == 0
    np.testing.assert_allclose(lr.singular_values[:10], dense.singular_values[:10], rtol=1e-6)
    A, M, B, C = burgers_reductions["system"]
    np.testing.assert_allclose(lr.W.T @ (M @ lr.V), np.eye(5), atol=1e-12)
    for transpose in (False, True):
        f = riccati_lr_radi(A, B, C, E=M, transpose=transpose)
        assert riccati_residual_norm(A, B, C, f.Z, E=M, transpose=transpose) <= 2 * TOL


def test_unstable_eigenvalue_kept_exactly_with_warning():
    """A + delta M 1 1^T M / (1^T M 1) moves only the mean mode, to +delta."""
    n, delta = 200, 1e-3
    A, M, B, C = burgers(n)
    m1 = M @ np.ones(n)
    Au = scipy.sparse.csc_array(A + delta * np.outer(m1, m1) / m1.sum())
    with pytest.warns(ReductionWarning, match="unstable eigenvalue"):
        proj = low_rank_balanced_truncation(Au, B, C, 3, E=M)
    assert proj.num_exact == 1
    np.testing.assert_allclose(proj.exact_eigenvalues, delta, rtol=1e-8)


def test_small_model_takes_the_dense_eigenvalue_path():
    """n = 60 < 100: the marginal eigenvalues come from a dense QZ instead of Arnoldi."""
    A, M, B, C = burgers(60)
    lr = low_rank_balanced_truncation(A, B, C, 4, E=M)
    dense = balanced_truncation(*explicit(A, M, B), C, 4)
    assert lr.num_exact == dense.num_exact == 1
    np.testing.assert_allclose(lr.singular_values[1:9], dense.singular_values[1:9], rtol=1e-6)


def test_stable_pencil_has_no_exact_modes():
    A, E, B, C = random_pencil(150, seed=6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        proj = low_rank_balanced_truncation(A, B, C, 4, E=E)
    assert proj.num_exact == 0
    Ai, Bi = explicit(A, E, B)
    dense = balanced_truncation(Ai, Bi, C, 4)
    np.testing.assert_allclose(proj.singular_values[:8], dense.singular_values[:8], rtol=1e-6)


# --- bad inputs -----------------------------------------------------------------------------

A0, E0, B0, C0 = random_pencil(120, seed=7)
BAD = [
    (dict(A=A0[:, :100]), r"A must be a non-empty square matrix \(n, n\), got shape \(120, 100\)"),
    (dict(E=E0[:100, :100]), r"E must be shape \(120, 120\), got shape \(100, 100\)"),
    (dict(B=B0[:100]), r"B must have shape \(120, m\) with m >= 1, got \(100, 3\)"),
    (dict(C=C0[:, :100]), r"C must have shape \(p, 120\) with p >= 1, got \(2, 100\)"),
    (dict(B=np.full((120, 1), np.nan)), "B must be finite"),
    (dict(order=0), r"order must satisfy 1 <= order <= n = 120, got 0"),
    (dict(order=2.5), "order must be an integer"),
    (dict(rank_tol=0.0), "rank_tol must be a finite number > 0"),
]


@pytest.mark.parametrize("reduce", [low_rank_balanced_truncation, low_rank_lqg_balanced_truncation])
@pytest.mark.parametrize("bad, message", BAD)
def test_bad_inputs(reduce, bad, message):
    args = dict(A=A0, B=B0, C=C0, order=2, E=E0) | bad
    with pytest.raises(ValueError, match=message):
        reduce(**args)


def test_bad_solver_arguments():
    with pytest.raises(ValueError, match="shifts must be"):
        lyapunov_lr_adi(A0, B0, E=E0, shifts=[-1.0, 2.0])
    with pytest.raises(ValueError, match="deflation Vm and Wm must have equal shapes"):
        lyapunov_lr_adi(A0, B0, E=E0, deflation=(np.ones((120, 1)), np.ones((120, 2))))
    with pytest.raises(ValueError, match="max_iter must be an integer >= 1"):
        lyapunov_lr_adi(A0, B0, max_iter=0)
    with pytest.raises(ValueError, match=r"R must have shape \(3, 3\)"):
        riccati_lr_radi(A0, B0, C0, E=E0, R=np.eye(2), transpose=True)
    with pytest.raises(ValueError, match="tol must be a finite number > 0"):
        riccati_lr_radi(A0, B0, C0, tol=-1.0)


def test_zero_input_matrix_is_rejected():
    with pytest.raises(ValueError, match="no controllable and observable part"):
        low_rank_balanced_truncation(A0, np.zeros((120, 2)), C0, 2, E=E0)


# --- the cyclic tridiagonal fast path of the shifted solves ---------------------------------


def cyclic_pencil(n: int, seed: int, corners: bool = True):
    """Random diagonally dominant cyclic tridiagonal (F, G) as csc arrays (the corners zero
    when ``corners`` is False: a plain tridiagonal pencil)."""
    rng = np.random.default_rng(seed)

    def one():
        M = scipy.sparse.diags(
            [rng.standard_normal(n - 1), rng.uniform(4.0, 6.0, n), rng.standard_normal(n - 1)],
            [-1, 0, 1], format="lil",
        )
        if corners:
            M[0, n - 1], M[n - 1, 0] = rng.standard_normal(2)
        return scipy.sparse.csc_array(M)

    return one(), one()


@pytest.mark.parametrize("corners", [True, False])
@pytest.mark.parametrize("p", [-0.7 + 2.3j, -1.3 + 0j])
@pytest.mark.parametrize("transpose", [False, True])
@pytest.mark.parametrize("use_compiled", [True, False])
def test_cyclic_fast_path_equals_splu(corners, p, transpose, use_compiled, monkeypatch):
    """Both fast paths (the compiled Thomas solve with numba, LAPACK gttrf/gttrs without)."""
    from torch_ilqr.systems import compiled

    if use_compiled and not compiled.available():
        pytest.skip("numba is not installed")
    monkeypatch.setattr(compiled, "available", lambda: use_compiled)
    F, G = cyclic_pencil(60, 3, corners)
    fast, slow = _ShiftedSolver(F, G), _ShiftedSolver(F, G, fast_path=False)
    assert fast.uses_fast_path and not slow.uses_fast_path
    R = np.random.default_rng(4).standard_normal((60, 7))
    for rhs in (R, R + 1j * R[:, ::-1]):  # real and complex right-hand sides
        X = fast(p, rhs, transpose)
        assert rel(X, slow(p, rhs, transpose)) < 1e-12
        M = (F + (p.real if p.imag == 0 else p) * G).toarray()
        assert rel((M.T if transpose else M) @ X, rhs) < 1e-12


def test_non_cyclic_pencil_takes_the_sparse_lu():
    A, E, B, _ = random_pencil(40, 5)
    solve = _ShiftedSolver(A, E)
    assert not solve.uses_fast_path
    X = solve(-1.0 + 0.5j, B)
    assert rel((A + (-1.0 + 0.5j) * E) @ X, B) < 1e-12
    F, G = cyclic_pencil(40, 6)
    G = G.tolil()
    G[0, 2] = 0.1  # one entry off the cyclic diagonals
    assert not _ShiftedSolver(F, scipy.sparse.csc_array(G)).uses_fast_path


def test_fast_path_bt_and_lqgbt_equal_the_splu_path(monkeypatch):
    A, M, B, C = burgers(300)
    assert _ShiftedSolver(A, M).uses_fast_path
    # ARPACK's random start vector (the marginal eigenvectors) moves the results at rounding
    # level, enough to change an iteration count; fix it so that only the solves differ
    eigs = scipy.sparse.linalg.eigs

    def seeded_eigs(op, *args, **kwargs):
        return eigs(op, *args, v0=np.linspace(1.0, 2.0, op.shape[0]), **kwargs)

    monkeypatch.setattr(scipy.sparse.linalg, "eigs", seeded_eigs)
    results = {}
    for fast_path in (True, False):
        if not fast_path:
            monkeypatch.setattr(shifted_solves, "_cyclic_diagonals", lambda *args: None)
            assert not _ShiftedSolver(A, M).uses_fast_path
        results[fast_path] = [reduce(A, B, C, 5, E=M) for reduce in (
            low_rank_balanced_truncation, low_rank_lqg_balanced_truncation)]
    for fast, slow in zip(results[True], results[False], strict=True):
        assert list(fast.solver_info["iterations"]) == list(slow.solver_info["iterations"])
        # the compressed ranks may differ by a column pair that sits at the 1e-8 cut-off
        assert np.abs(np.subtract(fast.gramian_ranks, slow.gramian_ranks)).max() <= 2
        values = slice(fast.num_exact, fast.num_exact + 20)
        assert rel(fast.singular_values[values], slow.singular_values[values]) < 1e-10
        # the oblique projector V W^T (n = 300), free of the SVD's column signs
        assert rel(fast.V @ fast.W.T, slow.V @ slow.W.T) < 1e-10
