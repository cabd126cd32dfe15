"""The initial state as an extra balancing input (``reduction.initial_state_inputs``,
``problems.balance(..., x0_input=...)``): a ROM that reproduces x0 where plain BT loses it."""

import numpy as np
import pytest
import scipy.sparse
import torch

import torch_ilqr as ti

EPS = np.finfo(np.float64).eps
N = 6


def _toy(descriptor: bool):
    """A = -diag(1..6) (with E = diag(1.5, ..., 1) for the descriptor case: the coordinate axes
    stay invariant), B reaching e1, e2 only, C seeing every state, x0 = e5: the reachable
    subspace of (A, B) is span{e1, e2}, that of (A, [B, E x0]) span{e1, e2, e5}."""
    A = -np.diag(np.arange(1.0, N + 1))
    E = np.diag(np.linspace(1.5, 1.0, N)) if descriptor else None
    B = np.zeros((N, 2))
    B[0, 0] = B[1, 1] = 1.0
    C = np.ones((1, N)) + 0.1 * np.arange(N)[None, :]
    x0 = np.zeros(N)
    x0[4] = 1.0
    return A, B, C, E, x0


def _lift_restrict(proj, E, x):
    """V Wᵀ E x (descriptor form) or V Wᵀ x: the ROM's reading of x, lifted."""
    W = proj.W if E is None or proj.E is None else (E.T @ proj.W)
    return proj.V @ (W.T @ x)


def _balance(kind, A, B, C, E, order, path, noise=None):
    E_in = None if E is None else (scipy.sparse.csr_matrix(E) if path == "low_rank" else E)
    A_in = scipy.sparse.csr_matrix(A) if path == "low_rank" else A
    if kind == "bt":
        return ti.reduction.balanced_truncation(A_in, B if noise is None else noise, C, order,
                                                E=E_in, method=path)
    return ti.reduction.lqg_balanced_truncation(A_in, B, C, order, E=E_in, method=path,
                                                noise_input=noise)


PATHS = [("bt", False, "dense"), ("bt", True, "dense"), ("bt", True, "low_rank"),
         ("lqgbt", False, "dense"), ("lqgbt", True, "dense"), ("lqgbt", True, "low_rank")]


@pytest.mark.parametrize(("kind", "descriptor", "path"), PATHS)
def test_x0_as_input_reproduces_an_unreachable_x0(kind, descriptor, path):
    A, B, C, E, x0 = _toy(descriptor)
    plain = _balance(kind, A, B, C, E, 2, path)
    # plain: V ⊂ span{e1, e2} ⟂ x0, so the lift of the restriction is at least |x0| = 1 off
    assert np.linalg.norm(_lift_restrict(plain, E, x0) - x0) >= 1.0 - 1e-12
    G = ti.reduction.initial_state_inputs(B, x0, E=E)
    aug = _balance(kind, A, B, C, E, 3, path, noise=G)
    # order 3 = the dimension of the reachable subspace ∋ x0: V Wᵀ is the identity there in
    # exact arithmetic; rounding of the Gramians (relative c·n·eps, times the low-rank solver's
    # residual tolerance 1e-10 on that path) amplified by the oblique projector |V| |W|
    gram_tol = 1e-10 if path == "low_rank" else N * EPS
    norm = np.linalg.norm(aug.V, 2) * np.linalg.norm(aug.W, 2) * (1 if E is None else
                                                                 np.linalg.norm(E, 2))
    err = np.linalg.norm(_lift_restrict(aug, E, x0) - x0)
    assert err <= 100 * gram_tol * norm * np.linalg.cond(A)


@pytest.mark.parametrize(("kind", "descriptor", "path"), PATHS)
def test_x0_in_the_range_of_b_gives_the_same_rom(kind, descriptor, path):
    A, B, C, E, _ = _toy(descriptor)
    x0 = B @ np.array([1.0, -2.0]) if E is None else np.linalg.solve(E, B @ [1.0, -2.0])
    plain = _balance(kind, A, B, C, E, 2, path)
    aug = _balance(kind, A, B, C, E, 2, path, noise=ti.reduction.initial_state_inputs(
        B, x0, E=E))
    # the same reachable subspace span{e1, e2}, of dimension = order: both oblique projectors
    # Rc (Loᵀ E Rc)⁺ Loᵀ E are the same matrix (basis-free), to rounding as above
    def projector(p):
        W = p.W if E is None or p.E is None else E.T @ p.W
        return p.V @ W.T
    gram_tol = 1e-10 if path == "low_rank" else N * EPS
    scale = max(np.linalg.norm(projector(p), 2) for p in (plain, aug))
    assert np.abs(projector(plain) - projector(aug)).max() <= 100 * gram_tol * scale * \
        np.linalg.cond(A)


@pytest.fixture(scope="module")
def burgers():
    pytest.importorskip("skfem", reason="the 2-D FEM problems need scikit-fem (extra 'fem')")
    return ti.problems_fem.burgers2d(n_side=12, horizon=100, amplitude=0.25)


def _energy_norm(problem, X):
    E = torch.as_tensor(problem.system.E.toarray())
    return torch.einsum("...i,ij,...j->...", X, E, X).sqrt()


@pytest.mark.parametrize("method", ["bt", "lqgbt"])
def test_quadratic_rom_survives_its_initial_state(burgers, method):
    """2-D Burgers (n = 100, actuators along y = 0.5, sensors along y = 0.75; the bump x0 at
    (0.35, 0.35) is neither well reached nor well seen): the uncontrolled ROM rollout, lifted,
    against the FOM's, each in the energy norm relative to |x0|."""
    P = burgers
    full = P.dynamics.rollout(P.x0, P.zero_controls())
    errors = {}
    for x0_input in (False, True):
        rom = ti.problems.reduce(P, ti.problems.balance(P, method, 10, x0_input=x0_input))
        X = rom.dynamics.rollout(rom.x0, rom.zero_controls()) @ rom.system.V.mT
        err = _energy_norm(P, X - full) / _energy_norm(P, P.x0)
        errors[x0_input] = float(err.max()) if bool(torch.isfinite(err).all()) else np.inf
        if x0_input:
            assert float(err[0]) <= 0.2  # x0 itself: the r = 10 basis keeps it to 20 %
    assert errors[True] <= 0.5  # the whole free trajectory stays within 50 % of |x0|
    assert errors[False] >= 4 * errors[True]  # plain BT: off by far more (or blown up)


def test_bad_arguments():
    B = np.ones((3, 1))
    with pytest.raises(ValueError, match="x0 must have shape"):
        ti.reduction.initial_state_inputs(B, np.ones(4))
    with pytest.raises(ValueError, match="scale"):
        ti.reduction.initial_state_inputs(B, np.ones(3), scale=0.0)
    with pytest.raises(ValueError, match="noise_input must have shape"):
        ti.reduction.lqg_balanced_truncation(-np.eye(3), B, B.T, 1, noise_input=np.ones((2, 1)))
