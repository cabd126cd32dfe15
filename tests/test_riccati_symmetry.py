"""Every Riccati / value-function recursion returns value Hessians that are symmetric bit for
bit, whatever the BLAS: ``torch.equal(S, S.mT)``, also when the weights are symmetric only up
to their last bit (as ``L @ L.T`` comes out of some BLAS kernels: MKL on AVX2 at n = 6, 16).

The weights below are such a matrix on purpose, so each test fails on any machine if a path
passes an input's rounding asymmetry on; the values themselves are checked against the torch
step (``lqr.riccati_step``), which the other test modules check against closed forms."""

import pytest
import torch

from tests.beyond_helpers import one_thread  # noqa: F401 (autouse)
from torch_ilqr._internal.sparse import ColumnPattern
from torch_ilqr.lq import adjoint as _adjoint
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.parallel import solve_lq
from torch_ilqr.lq.riccati import lqr, riccati_step

F64 = torch.float64
compiled = pytest.mark.skipif(not compiled_lq.available(), reason="numba is not installed")
# below and from compiled_lq.BLAS_MIN_N = 12: the kernel's loops and its BLAS products
SIZES = [(6, 2), (16, 3)]


def _last_bit_asymmetric(M: torch.Tensor) -> torch.Tensor:
    """M (..., n, n) symmetric with the entries above the diagonal moved up by one ulp."""
    upper = torch.ones(M.shape[-2:], dtype=torch.bool).triu(1)
    W = torch.where(upper, torch.nextafter(M, torch.tensor(float("inf"), dtype=M.dtype)), M)
    assert not torch.equal(W, W.mT)
    return W


def _weights(n, m, g):
    Lq, Lr = torch.randn(n, n, generator=g, dtype=F64), torch.randn(m, m, generator=g, dtype=F64)
    Q = Lq @ Lq.T / n + 0.1 * torch.eye(n, dtype=F64)
    R = Lr @ Lr.T / m + torch.eye(m, dtype=F64)
    return _last_bit_asymmetric(Q), _last_bit_asymmetric(R), _last_bit_asymmetric(2 * Q)


def _lq_problem(Bn, N, n, m, seed=0):
    g = torch.Generator().manual_seed(seed)

    def rnd(*shape):
        return torch.randn(*shape, generator=g, dtype=F64)

    Q, R, Qf = _weights(n, m, g)
    return dict(A=rnd(Bn, N, n, n) / n**0.5, Bu=rnd(Bn, N, n, m), d=rnd(Bn, N, n), Q=Q, R=R,
                Qf=Qf, q=rnd(Bn, N, n), r=rnd(Bn, N, m), qN=rnd(Bn, n))


def _torch_sweep_S0(p, mu=None):
    """S_0 (B, n, n) by ``riccati_step`` swept from S_N = Q_f (no defects), asserting every
    S_k on the way symmetric bit for bit."""
    N = p["Bu"].shape[1]
    S, s = p["Qf"].expand(p["Bu"].shape[0], -1, -1), p["qN"]
    for t in reversed(range(N)):
        step = riccati_step(S, s, p["A"][:, t], p["Bu"][:, t], p["Q"], p["R"], p["q"][:, t],
                            p["r"][:, t], mu)
        S, s = step.S, step.s
        assert torch.equal(S, S.mT)
    return S


@pytest.mark.parametrize("method", [pytest.param("compiled", marks=compiled), "scan"])
@pytest.mark.parametrize("n,m", SIZES)
def test_lq_value_hessians_are_symmetric(method, n, m):
    p = _lq_problem(3, 15, n, m, seed=n)
    S = solve_lq(**p, method=method).S
    assert torch.equal(S, S.mT)


@compiled
@pytest.mark.parametrize("shift", [False, True])
@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("n,m", SIZES)
def test_compiled_backward_value_hessian_is_symmetric(n, m, sparse, shift):
    """Dense A and A in CSC form (30 % nonzeros), loops and BLAS, with and without the LM
    shift: S_0 symmetric bit for bit, and equal to the torch sweep's.  A is small, so that
    S_k ≈ Q and Q's last-bit asymmetry reaches S_k unless the sum is symmetric by its order.

    Tolerance: both sweeps form the same sums in another order; each entry of S_k is a sum
    of terms of size <= c |S| (Q, AᵀS A, Q_uxᵀK; c ~ 10 with the cancellation), each with
    <= n + m products, so one step errs by <= c (n + m) eps |S|, and the N steps add up
    (the closed loop does not amplify here: |S_k| stays O(1)): c N (n + m) eps max |S|."""
    p = _lq_problem(2, 12, n, m, seed=10 * n + sparse)
    g = torch.Generator().manual_seed(n)
    p["A"] = 0.1 * p["A"] * (torch.rand(n, n, generator=g) < 0.3)
    mu = torch.tensor([0.5, 2.0], dtype=F64) if shift else None
    args = [p[k] for k in ("A", "Bu", "Q", "R", "Qf", "q", "r", "qN")]
    pattern = ColumnPattern(p["A"].ne(0).flatten(0, 1).any(0)) if sparse else None
    if sparse:
        args[0] = pattern.gather(p["A"])
    *_, pd, finite, S0 = compiled_lq.riccati_backward(*args, mu, pattern=pattern,
                                                      with_value=True)
    assert pd.all() and finite.all()
    assert torch.equal(S0, S0.mT)
    want = _torch_sweep_S0(p, mu)
    N, eps = p["Bu"].shape[1], torch.finfo(F64).eps
    torch.testing.assert_close(S0, want, rtol=0.0,
                               atol=10 * N * (n + m) * eps * float(want.abs().max()))


@pytest.mark.parametrize("n,m", SIZES)
def test_lqr_value_matrices_are_symmetric(n, m):
    g = torch.Generator().manual_seed(n)
    Q, R, Qf = _weights(n, m, g)
    A = torch.randn(20, n, n, generator=g, dtype=F64) / n**0.5
    Bu = torch.randn(20, n, m, generator=g, dtype=F64)
    P = lqr(A, Bu, Q, R, Qf, 20).P
    assert torch.equal(P, P.mT)


@pytest.mark.parametrize("n,m", [(3, 1), (9, 1), (4, 3)])
def test_adjoint_value_matrices_are_symmetric(n, m):
    """The batch-last scalar-control sweep (m = 1, 1 + n <= 8), and the general one."""
    g = torch.Generator().manual_seed(n + m)
    Bn, N = 3, 10

    def rnd(*shape):
        return torch.randn(*shape, generator=g, dtype=F64)

    M = rnd(Bn, N, n + m, n + m)
    H = _last_bit_asymmetric(M @ M.mT / (n + m) + torch.eye(n + m, dtype=F64))
    MN = rnd(Bn, n, n)
    HN = _last_bit_asymmetric(MN @ MN.mT / n + torch.eye(n, dtype=F64))
    A, Bu, g_ = 0.3 * rnd(Bn, N, n, n) + torch.eye(n, dtype=F64), rnd(Bn, N, n, m), \
        rnd(Bn, N, n + m)
    gN = rnd(Bn, n)
    if m == 1 and 1 + n <= _adjoint.SCALAR_CONTROL_MAX_STATE:
        *_, ok, S = _adjoint._adjoint_scalar_control(H, HN, A, Bu, g_, gN)
    else:
        _, ok, S = _adjoint._riccati_general(H, HN, A, Bu, g_, gN)
    assert ok.all()
    assert torch.equal(S, S.mT)
