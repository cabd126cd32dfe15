"""Inputs in the forms users hand over: NumPy views with negative strides, sparse matrices
where dense ones are taken, and costs whose shapes do not fit the dynamics."""

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
import torch

import torch_ilqr as ti
from torch_ilqr._internal.validation import as_tensor, batch_inputs

EPS = np.finfo(np.float64).eps


def _reversed_views(a: np.ndarray):
    """Views of ``a``'s values with negative strides: flipud of a flipud copy, and [::-1] of a
    reversed copy (same values as ``a``, no contiguous buffer)."""
    return np.flipud(np.flipud(a).copy()), a[::-1].copy()[::-1]


@pytest.mark.parametrize("value", [np.arange(6.0), np.arange(12.0).reshape(3, 4),
                                   np.arange(24.0).reshape(2, 3, 4)])
def test_negative_stride_views_are_read_like_their_copies(value):
    for view in _reversed_views(value):
        assert any(s < 0 for s in view.strides)
        assert torch.equal(as_tensor(view, "v"), torch.as_tensor(value))


def test_every_argument_kind_accepts_negative_stride_views():
    Q, R = np.diag([2.0, 1.0]), np.array([[0.5]])
    target, x0 = np.array([0.3, -0.1]), np.array([0.2, 0.0])
    U0 = np.linspace(0.0, 1.0, 20).reshape(10, 2)[:, :1].copy()
    flipped = {name: _reversed_views(v)[i % 2] for i, (name, v) in
               enumerate(dict(Q=Q, R=R, target=target, x0=x0, U0=U0).items())}
    ref = ti.QuadraticCost(Q, R, Q, target=target)
    got = ti.QuadraticCost(flipped["Q"], flipped["R"], flipped["Q"], target=flipped["target"])
    for name in ("Q", "R", "Qf", "target", "running_target"):
        assert torch.equal(getattr(got, name), getattr(ref, name)), name
    batch = batch_inputs(flipped["x0"], 2, U0=flipped["U0"], m=1)
    assert torch.equal(batch.x0[0], torch.as_tensor(x0))
    assert torch.equal(batch.U0[0], torch.as_tensor(U0))
    A, B = np.array([[0.0, 1.0], [-1.0, 0.1]]), np.array([[0.0], [1.0]])
    sys_ = ti.systems.QuadraticSystem(np.flipud(np.flipud(A).copy()), np.zeros((2, 4)),
                                      B[::-1].copy()[::-1], C=np.eye(2)[::-1][::-1])
    assert torch.equal(sys_.A, torch.as_tensor(A)) and torch.equal(sys_.B, torch.as_tensor(B))


def test_non_numeric_input_says_what_is_wrong():
    with pytest.raises(ValueError, match=r"B must be array-like of numbers .*got str"):
        as_tensor("abc", "B")
    with pytest.raises(ValueError, match=r"got a ndarray of dtype object and shape \(2,\)"):
        as_tensor(np.array([1.0, "x"], dtype=object), "B")


# -- sparse matrices where a model takes dense ones -------------------------------------------
SPARSE_FORMS = {
    "torch CSR": lambda M: M.to_sparse_csr(),
    "torch COO": lambda M: M.to_sparse(),
    "scipy CSC": lambda M: scipy.sparse.csc_matrix(M.numpy()),
}


@pytest.mark.filterwarnings("ignore:Sparse CSR tensor support is in beta")
@pytest.mark.parametrize("form", SPARSE_FORMS)
def test_sparse_A_of_a_dense_model_names_the_argument_and_the_sparse_class(form):
    A = SPARSE_FORMS[form](torch.eye(3, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"A must be a dense tensor or array, got a .*sparse"
                                         r".* of shape \(3, 3\).*DescriptorQuadraticSystem"):
        ti.systems.QuadraticSystem(A, torch.zeros(3, 9), torch.ones(3, 1))
    with pytest.raises(ValueError, match=r"^A must be a dense tensor or array"):
        ti.lqr(A, np.ones((3, 1)), np.eye(3), np.eye(1), np.eye(3), 5)


@pytest.mark.filterwarnings("ignore:Sparse CSR tensor support is in beta")
def test_torch_sparse_cost_weight_points_to_the_sparse_weights():
    Q = torch.eye(2, dtype=torch.float64).to_sparse_csr()
    with pytest.raises(ValueError, match=r"Q must be a dense tensor.*layout torch.sparse_csr"
                                         r".*scipy.sparse matrix or a SparseMatrix"):
        ti.QuadraticCost(Q, torch.eye(1), torch.eye(2))


# -- a cost that does not fit the dynamics ----------------------------------------------------
def _pendulum():
    return ti.discretize(ti.systems.InvertedPendulum(), 0.02, "rk4")


@pytest.mark.parametrize("kwargs, match", [
    (dict(Q=np.eye(3), Qf=np.eye(3)),
     r"^Q has shape \(3, 3\) but the dynamics have n = 2 states: expected \(2, 2\)$"),
    (dict(R=np.eye(2)),
     r"^R has shape \(2, 2\) but the dynamics have m = 1 controls: expected \(1, 1\)$"),
    (dict(target=np.zeros(3), Q=np.eye(3), Qf=np.eye(3)), r"^Q has shape \(3, 3\)"),
    (dict(Q=np.stack([np.eye(3)] * 4), Qf=np.eye(3)),
     r"^Q has shape \(4, 3, 3\) but the dynamics have n = 2 states: expected \(B, 2, 2\)$"),
])
def test_ilqr_names_the_cost_term_that_does_not_fit_the_dynamics(kwargs, match):
    args = dict(Q=np.eye(2), R=np.eye(1), Qf=np.eye(2)) | kwargs
    with pytest.raises(ValueError, match=match):
        ti.ILQR(_pendulum(), ti.QuadraticCost(**args))


def test_inconsistent_cost_terms_name_the_term_that_set_n():
    with pytest.raises(ValueError, match=r"^Qf has shape \(2, 2\) but Q has shape \(3, 3\) "
                                         r"\(n = 3 states\): expected \(3, 3\)"):
        ti.QuadraticCost(np.eye(3), np.eye(1), np.eye(2))


def test_autodiff_cost_dimensions_are_checked_one_by_one():
    cost = ti.AutodiffCost(lambda x, u: (x * x).sum(-1), lambda x: (x * x).sum(-1),
                           control_dim=2)
    with pytest.raises(ValueError, match=r"cost.control_dim is 2 but the dynamics have m = 1"):
        ti.ILQR(_pendulum(), cost)


# -- DAREX cases: the long-horizon Riccati recursion against scipy's DARE solution -----------
def _darex():
    """Cases of the DAREX collection (Benner, Laub & Mehrmann 1995) as in SciPy's tests of
    solve_discrete_are, those with Q PSD and R PD: #1, #2 and #15 (B = flipud(...))."""
    return {
        "1": (np.array([[4.0, 3.0], [-4.5, -3.5]]), np.array([[1.0], [-1.0]]),
              np.array([[9.0, 6.0], [6.0, 4.0]]), np.array([[1.0]])),
        "2": (np.array([[0.9512, 0.0], [0.0, 0.9048]]),
              np.array([[4.877, 4.877], [-1.1895, 3.569]]),
              np.array([[0.005, 0.0], [0.0, 0.02]]), np.array([[1.0 / 3.0, 0.0], [0.0, 3.0]])),
        "15": (np.eye(100, k=1), np.flipud(np.eye(100, 1)), np.eye(100), np.array([[1.0]])),
    }


def _dare_residual(X, a, b, q, r):
    """Res(X) = AᵀXA − X − AᵀXB (R + BᵀXB)⁻¹ BᵀXA + Q."""
    return a.T @ X @ a - X - a.T @ X @ b @ np.linalg.solve(r + b.T @ X @ b, b.T @ X @ a) + q


def _horizon(Acl: np.ndarray) -> int:
    """The N with ‖A_clᴺ‖₂² < eps: P_0 − X decays like (A_clᵀ)ᴺ (·) A_clᴺ (non-normal A_cl,
    e.g. #15's shift, can take far longer than ρ(A_cl)^{2N} says)."""
    M, N = np.eye(len(Acl)), 0
    while np.linalg.norm(M, 2) ** 2 >= EPS:
        M, N = Acl @ M, N + 1
    return N


@pytest.mark.parametrize("case", ["1", "2", "15"])
def test_long_horizon_riccati_converges_to_scipys_dare_solution(case):
    a, b, q, r = _darex()[case]
    X = scipy.linalg.solve_discrete_are(a, b, q, r)
    K = np.linalg.solve(r + b.T @ X @ b, b.T @ X @ a)
    Acl = a - b @ K
    N = _horizon(Acl)
    P = ti.lqr(a, b, q, r, q, N).P[0].numpy()
    # To first order P − X* solves the Stein equation δ − A_clᵀ δ A_cl = Res, so
    # ‖P − X*‖₂ ≤ ‖L‖₂ ‖Res(P)‖₂ with L = Σ_k (A_clᵀ)^k A_cl^k (Loewner bound); the same for
    # SciPy's X.  Factor 2 for the neglected second order; the residuals' own rounding,
    # ~ n eps (‖A‖² + 1) ‖X‖, is a floor under each.
    L = scipy.linalg.solve_discrete_lyapunov(Acl.T, np.eye(len(a)))
    floor = len(a) * EPS * (np.linalg.norm(a, 2) ** 2 + 1) * np.linalg.norm(X, 2)
    res = sum(max(np.linalg.norm(_dare_residual(M, a, b, q, r), 2), floor) for M in (P, X))
    tol = 2.0 * np.linalg.norm(L, 2) * res
    assert np.linalg.norm(P - X, 2) <= tol
    assert tol <= 1e-8 * np.linalg.norm(X, 2)  # the bound is informative
