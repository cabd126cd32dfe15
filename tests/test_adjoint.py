"""The adjoint LQ sweeps (torch_ilqr/lq/adjoint.py) against a dense solve of the KKT system."""

import pytest
import torch

from torch_ilqr.lq import adjoint as _adjoint


def _problem(Bn, N, n, m, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    M = r(Bn, N, n + m, n + m)
    H = M @ M.mT / (n + m) + 0.5 * torch.eye(n + m, dtype=torch.float64)
    HN = r(Bn, n, n)
    HN = HN @ HN.mT / n
    return H, HN, 0.3 * r(Bn, N, n, n) + torch.eye(n, dtype=torch.float64), r(Bn, N, n, m), \
        r(Bn, N + 1, n), r(Bn, N, m)


def _dense_kkt(H, HN, A, Bu, gX, gU, fixed):
    """w_x, w_u, ν of one member by one dense solve of the stationarity conditions
    [∇²ℒ, Cᵀ; C, 0] [z; ν] = [ḡ; 0] with the fixed controls' rows and columns dropped."""
    N, m = gU.shape
    n = gX.shape[-1]
    nz = N * (n + m) + n  # z = (x_0, u_0, x_1, u_1, ..., x_N); x_0 = 0 is a constraint
    K = torch.zeros(nz + (N + 1) * n, nz + (N + 1) * n, dtype=torch.float64)
    rhs = torch.zeros(K.shape[0], dtype=torch.float64)
    at = lambda k: k * (n + m)  # noqa: E731
    for k in range(N):
        K[at(k):at(k) + n + m, at(k):at(k) + n + m] = H[k]
        rhs[at(k):at(k) + n] = gX[k]
        rhs[at(k) + n:at(k) + n + m] = gU[k]
    K[at(N):at(N) + n, at(N):at(N) + n] = HN
    rhs[at(N):at(N) + n] = gX[N]
    c0 = nz
    K[c0:c0 + n, :n] = torch.eye(n, dtype=torch.float64)  # x_0 = 0
    for k in range(N):  # x_{k+1} − A x_k − B u_k = 0
        r = c0 + (k + 1) * n
        K[r:r + n, at(k + 1):at(k + 1) + n] = torch.eye(n, dtype=torch.float64)
        K[r:r + n, at(k):at(k) + n] = -A[k]
        K[r:r + n, at(k) + n:at(k) + n + m] = -Bu[k]
    K[:nz, nz:] = K[nz:, :nz].T
    keep = torch.ones(K.shape[0], dtype=torch.bool)
    for k in range(N):
        keep[at(k) + n:at(k) + n + m] = ~fixed[k]
    sol = torch.zeros(K.shape[0], dtype=torch.float64)
    sol[keep] = torch.linalg.solve(K[keep][:, keep], rhs[keep])
    z = sol[:nz]
    wx = torch.stack([z[at(k):at(k) + n] for k in range(N + 1)])
    wu = torch.stack([z[at(k) + n:at(k) + n + m] for k in range(N)])
    # the solve's multipliers of x_{k+1} = ... are −ν_{k+1} in the sign of adjoint_lq
    nu = -sol[nz:].reshape(N + 1, n)[1:]
    return wx, wu, nu


@pytest.mark.parametrize("n, m", [(2, 1), (4, 1), (3, 2), (7, 1)])
@pytest.mark.parametrize("with_fixed", [False, True])
def test_adjoint_lq_equals_dense_kkt_solve(n, m, with_fixed):
    """Both sweeps (m = 1: the batch-last closed form; else the general one), with and
    without fixed controls, against a dense solve; rtol 1e-10."""
    Bn, N = 3, 9
    H, HN, A, Bu, gX, gU = _problem(Bn, N, n, m)
    fixed = (torch.rand(Bn, N, m, generator=torch.Generator().manual_seed(1)) < 0.3) \
        if with_fixed else None
    wx, wu, nu, ok = _adjoint.adjoint_lq(H, HN, A, Bu, gX, gU, fixed)
    assert bool(ok.all())
    for b in range(Bn):
        fb = torch.zeros(N, m, dtype=torch.bool) if fixed is None else fixed[b]
        ref = _dense_kkt(H[b], HN[b], A[b], Bu[b], gX[b], gU[b], fb)
        for got, want in zip((wx[b], wu[b], nu[b]), ref, strict=True):
            torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10 * float(want.abs().max()))
    if fixed is not None:
        assert bool((wu[fixed] == 0).all())


def test_scalar_and_general_sweeps_agree():
    """The m = 1 batch-last path equals the general path (forced) to rounding."""
    H, HN, A, Bu, gX, gU = _problem(5, 30, 3, 1, seed=2)
    fast = _adjoint.adjoint_lq(H, HN, A, Bu, gX, gU)
    limit = _adjoint.SCALAR_CONTROL_MAX_STATE
    try:
        _adjoint.SCALAR_CONTROL_MAX_STATE = 0
        general = _adjoint.adjoint_lq(H, HN, A, Bu, gX, gU)
    finally:
        _adjoint.SCALAR_CONTROL_MAX_STATE = limit
    for a, b in zip(fast[:3], general[:3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12 * float(b.abs().max()))


def test_affine_sweep_forward_and_reverse():
    g = torch.Generator().manual_seed(3)
    M = torch.randn(2, 6, 3, 3, generator=g, dtype=torch.float64)
    c = torch.randn(2, 6, 3, generator=g, dtype=torch.float64)
    y = torch.randn(2, 3, generator=g, dtype=torch.float64)
    fwd, rev = _adjoint.affine_sweep(M, c, y), _adjoint.affine_sweep(M, c, y, reverse=True)
    yf, yr = [y], [y]
    for k in range(6):
        yf.append((M[:, k] @ yf[-1].unsqueeze(-1)).squeeze(-1) + c[:, k])
    for k in reversed(range(6)):
        yr.insert(0, (M[:, k] @ yr[0].unsqueeze(-1)).squeeze(-1) + c[:, k])
    torch.testing.assert_close(fwd, torch.stack(yf, 1), rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(rev, torch.stack(yr, 1), rtol=1e-14, atol=1e-14)
