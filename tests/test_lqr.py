"""ti.lqr against the closed-form least-squares solution of the stacked problem."""

from types import SimpleNamespace

import pytest
import torch

import torch_ilqr as ti
from tests.conftest import random_controllable
from torch_ilqr.lq.riccati import augment, augmented_riccati_step, stage_cost_matrix, stage_matrices


def thesis_riccati_step(S, s, A, B, Q, R, qx, ru, mu=None):
    """Eqs. (2.16)-(2.18) written out (independent of the library's homogeneous form):
    Q_uu = R + BᵀSB (+ shift), K = −Q_uu⁻¹ BᵀSA, k = −Q_uu⁻¹ Q_u, and the value update
    consistent with the (possibly shifted) gains (Tassa, Erez & Todorov 2012, eq. 11)."""
    BtS = B.mT @ S
    Quu = R + BtS @ B
    Qux = BtS @ A
    Qu = ru + (B.mT @ s.unsqueeze(-1)).squeeze(-1)
    Qx = qx + (A.mT @ s.unsqueeze(-1)).squeeze(-1)
    Qxx = Q + A.mT @ S @ A
    Quu_reg = Quu
    if mu is not None:
        m = Quu.shape[-1]
        Quu_reg = Quu + (mu * Quu.diagonal(dim1=-2, dim2=-1).sum(-1) / m)[..., None, None] \
            * torch.eye(m, dtype=Quu.dtype)
    sol = -torch.linalg.solve(Quu_reg, torch.cat([Qu.unsqueeze(-1), Qux], dim=-1))
    k, K = sol[..., 0], sol[..., 1:]
    Quu_k = (Quu @ k.unsqueeze(-1)).squeeze(-1)
    S_new = Qxx + K.mT @ (Quu @ K + Qux) + Qux.mT @ K
    s_new = Qx + (K.mT @ (Quu_k + Qu).unsqueeze(-1)).squeeze(-1) + (
        Qux.mT @ k.unsqueeze(-1)).squeeze(-1)
    return SimpleNamespace(S=0.5 * (S_new + S_new.mT), s=s_new, K=K, k=k,
                           d1=(k * Qu).sum(-1), d2=(k * Quu_k).sum(-1))



def stacked_optimum(As, Bs, Q, R, Qf, x0):
    """Minimize (2.2) over U directly: X = Φ x0 + Γ U, J = XᵀQ̄X + UᵀR̄U (dense, exact)."""
    N, n, m = len(As), Q.shape[0], R.shape[0]
    Phi = [torch.eye(n)]
    for A in As:
        Phi.append(A @ Phi[-1])
    Gam = torch.zeros((N + 1) * n, N * m)
    for k in range(1, N + 1):
        for j in range(k):
            T = torch.eye(n)
            for i in range(j + 1, k):
                T = As[i] @ T
            Gam[k * n:(k + 1) * n, j * m:(j + 1) * m] = T @ Bs[j]
    Qbar = torch.block_diag(*([Q] * N + [Qf]))
    Rbar = torch.block_diag(*([R] * N))
    Phi = torch.cat(Phi, 0)
    H = Gam.T @ Qbar @ Gam + Rbar
    U = -torch.linalg.solve(H, Gam.T @ Qbar @ Phi @ x0)
    X = Phi @ x0 + Gam @ U
    return U.reshape(N, m), X.reshape(N + 1, n), X @ Qbar @ X + U @ Rbar @ U


@pytest.mark.parametrize("n,m,N,varying", [(3, 1, 8, False), (4, 2, 12, False), (3, 2, 6, True)])
def test_lqr_matches_stacked_least_squares(n, m, N, varying):
    g = torch.Generator().manual_seed(n * 10 + m)
    if varying:
        As = [random_controllable(n, m, s)[0] for s in range(N)]
        Bs = [torch.randn(n, m, generator=g) for _ in range(N)]
        A, B = torch.stack(As), torch.stack(Bs)
    else:
        A, B = random_controllable(n, m, seed=n + m)
        As, Bs = [A] * N, [B] * N
    L = torch.randn(n, n, generator=g)
    Q, Qf = L @ L.T / n, torch.eye(n) * 2.0
    R = torch.eye(m) * 0.3 + 0.1
    x0 = torch.randn(n, generator=g)
    sol = ti.lqr(A, B, Q, R, Qf, N)
    X, U = sol.rollout(x0)
    U_ref, X_ref, J_ref = stacked_optimum(As, Bs, Q, R, Qf, x0)
    torch.testing.assert_close(U, U_ref, rtol=0, atol=1e-10)
    torch.testing.assert_close(X, X_ref, rtol=0, atol=1e-10)
    torch.testing.assert_close(sol.cost(x0), J_ref, rtol=1e-10, atol=0)
    assert sol.K.shape == (N, m, n) and sol.P.shape == (N + 1, n, n)


def test_lqr_batched_per_step_matrices():
    A, B = random_controllable(3, 1, seed=3)
    N = 5
    Ab = torch.stack([A * s for s in (1.0, 0.5)])[:, None].expand(2, N, 3, 3)
    Bb = B.expand(2, N, 3, 1)
    sol = ti.lqr(Ab, Bb, torch.eye(3), torch.eye(1), torch.eye(3), N)
    for i, s in enumerate((1.0, 0.5)):
        ref = ti.lqr(A * s, B, torch.eye(3), torch.eye(1), torch.eye(3), N)
        torch.testing.assert_close(sol.K[i], ref.K, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(R=-torch.eye(1)), "R must be symmetric positive definite"),
        (dict(Q=torch.tensor([[1.0, 2.0], [0.0, 1.0]])), "Q must be symmetric"),
        (dict(N=0), "N must be >= 1"),
        (dict(B=torch.zeros(3, 1)), "A must be"),
    ],
)
def test_lqr_bad_input(kwargs, match):
    args = dict(A=torch.eye(2), B=torch.ones(2, 1), Q=torch.eye(2), R=torch.eye(1),
                Qf=torch.eye(2), N=3)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        ti.lqr(**args)


@pytest.mark.parametrize("m", [1, 2])  # m = 1 takes the scalar division path
@pytest.mark.parametrize("with_mu", [False, True])
def test_augmented_step_equals_the_thesis_form(with_mu, m):
    """One step in homogeneous coordinates == eqs. (2.16)-(2.18) written out, and so is the
    library's riccati_step (the same step in the thesis's notation)."""
    g = torch.Generator().manual_seed(7)
    Bn, n = 4, 3
    L = torch.randn(Bn, n, n, generator=g)
    S = L @ L.mT
    s = torch.randn(Bn, n, generator=g)
    A, B = torch.randn(Bn, n, n, generator=g), torch.randn(Bn, n, m, generator=g)
    Q, R = torch.eye(n) * 0.7, torch.eye(m) * 0.2
    qx, ru = torch.randn(Bn, n, generator=g), torch.randn(Bn, m, generator=g)
    mu = torch.full((Bn,), 0.3) if with_mu else None
    ref = thesis_riccati_step(S, s, A, B, Q, R, qx, ru, mu)
    lib = ti.riccati_step(S, s, A, B, Q, R, qx, ru, mu)
    for key in ("S", "s", "K", "k", "d1", "d2"):
        torch.testing.assert_close(getattr(lib, key), getattr(ref, key), rtol=1e-12, atol=1e-12)
    assert bool(lib.ok.all())
    St = torch.zeros(Bn, n + 1, n + 1)
    St[:, 0, 1:], St[:, 1:, 0], St[:, 1:, 1:] = s, s, S
    L = stage_matrices(stage_cost_matrix(Q, R), torch.cat([qx, ru], -1))
    aug = augmented_riccati_step(St, augment(A, B), L, mu)
    d1 = (aug.G[..., 0] * aug.Qu).sum(-1)
    d2 = aug.S[:, 0, 0] - 2 * d1  # the constant term accumulates 2 kᵀQ_u + kᵀQ_uu k
    for got, want in ((aug.S[:, 1:, 1:], ref.S), (aug.S[:, 1:, 0], ref.s), (aug.G[..., 1:], ref.K),
                      (aug.G[..., 0], ref.k), (d1, ref.d1), (d2, ref.d2)):
        torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("m", [1, 2])
def test_augmented_step_flags_indefinite_quu(m):
    """Q_uu = R + BᵀSB not positive definite (R < 0, S = 0): ok is False, in both solve paths."""
    n, Bn = 2, 3
    St = torch.zeros(Bn, n + 1, n + 1)
    F = augment(torch.eye(n).expand(Bn, n, n), torch.ones(Bn, n, m))
    R = -torch.eye(m) * torch.tensor([1.0, -1.0, 2.0])[:, None, None]  # member 1 is PD
    L = stage_matrices(stage_cost_matrix(torch.eye(n), R), torch.ones(Bn, n + m))
    aug = augmented_riccati_step(St, F, L)
    assert aug.ok.tolist() == [False, True, False]
