"""Parallel-in-time solve of the LQ subproblem with defects (Särkkä & García-Fernández,
"Temporal parallelization of dynamic programming and linear quadratic control", IEEE TAC
68(2), 2023): the value functions by one associative scan over time, the state update by a
scan of affine maps; O(log N) sequential depth, no Python loop over time.

Half-cost convention (as ``torch_ilqr.lq.riccati``): minimize over δx, δu
  Σ_k ½ δx_kᵀQ δx_k + q_kᵀδx_k + ½ δu_kᵀR δu_k + r_kᵀδu_k  +  ½ δx_NᵀQ_f δx_N + q_Nᵀδx_N
s.t. δx_{k+1} = A_k δx_k + B_k δu_k + d_k, δx_0 = 0.
Shapes: A (B, N, n, n), Bu (B, N, n, m), d, q (B, N, n), r (B, N, m), q_N (B, n);
Q, Q_f (n, n) or (B, n, n); R (m, m), (B, m, m) or per step (B, N, m, m) symmetric positive
definite.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch
from torch import Tensor

from torch_ilqr._internal.linalg import matvec, symmetric_part
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.riccati import _solve_positive_definite
from torch_ilqr.lq.scan import affine_scan, associative_scan


@dataclass(frozen=True)
class ParallelLQSolution:
    S: Tensor   # (B, N+1, n, n) value Hessians: V_k(δx) = ½ δxᵀ S_k δx + s_kᵀ δx + const
    s: Tensor   # (B, N+1, n)
    G: Tensor   # (B, N, m, 1+n) [k | K]: δu_k = k_k + K_k δx_k
    dX: Tensor  # (B, N+1, n) optimal δx (δx_0 = 0)
    dU: Tensor  # (B, N, m)   optimal δu
    ok: Tensor  # (B,) bool, every R + BᵀS_{k+1}B positive definite and all finite
    model: Tensor  # (B, 3) the step's model, ``step_model``


def _combine(first, then):
    """Särkkä & García-Fernández (2023), Lemma 8: the element of steps i→k from i→j, j→k.
    An element is the conditional value function
    V(x_i | x_k) = max_λ ½ x_iᵀJ x_i − x_iᵀη + λᵀ(x_k − A x_i − b) − ½ λᵀC λ, packed as
    P = [A | b | C | η | J] (..., n, 3n+2) so that the scan slices one tensor per level.
    With M = I + C₁J₂ (C, J symmetric, so M⁻ᵀ = (I + J₂C₁)⁻¹) and Y = M⁻¹ [A₁ | b₁ + C₁η₂ | C₁]:
    A = A₂Y_A, b = A₂Y_b + b₂, C = A₂Y_C A₂ᵀ + C₂, [η | J] = Y_Aᵀ [η₂ − J₂b₁ | J₂A₁] + [η₁ | J₁]."""
    (P1,), (P2,) = first, then
    lead, n, w = P1.shape[:-2], P1.shape[-2], P1.shape[-1]
    P1, P2 = P1.reshape(-1, n, w), P2.reshape(-1, n, w)  # 3-dim: torch.bmm throughout
    Ab1, C1, eJ1 = torch.split_with_sizes(P1, (n + 1, n, n + 1), dim=-1)
    A2, b2, C2, e2, J2 = _unpack(P2)
    pad, col_b = _constants(n, P1.dtype, P1.device)
    Ce, M = torch.split_with_sizes(torch.baddbmm(pad, C1, P2[..., 2 * n + 1:]), (1, n), dim=-1)
    Minv = torch.linalg.inv_ex(M)[0]  # (batched LAPACK: faster than solve_ex beyond ~50)
    Y = torch.bmm(Minv, torch.addcmul(P1[..., :2 * n + 1], Ce, col_b))  # M⁻¹ [A₁|b₁+C₁η₂|C₁]
    A, b, Z_C = torch.split_with_sizes(torch.bmm(A2, Y), (n, 1, n), dim=-1)
    C = torch.baddbmm(C2, Z_C, A2.mT)
    JA, Jb = torch.split_with_sizes(torch.bmm(J2, Ab1), (n, 1), dim=-1)  # J₂A₁, J₂b₁
    e, J = torch.split_with_sizes(
        torch.baddbmm(eJ1, Y[..., :n].mT, torch.cat([e2 - Jb, JA], dim=-1)), (1, n), dim=-1)
    out = torch.cat([A, b + b2, symmetric_part(C), e, symmetric_part(J)], dim=-1)
    return (out.view(*lead, n, w),)


@functools.cache
def _constants(n: int, dtype, device) -> tuple[Tensor, Tensor]:
    """[0 | I] (n, 1+n), so that C₁ [η₂ | J₂] + [0 | I] = [C₁η₂ | I + C₁J₂], and e_n (2n+1,),
    the b column of [A | b | C]; made once per size, dtype and device (never written to)."""
    pad = torch.zeros(n, 1 + n, dtype=dtype, device=device)
    pad[:, 1:] = torch.eye(n, dtype=dtype, device=device)
    col_b = torch.zeros(2 * n + 1, dtype=dtype, device=device)
    col_b[n] = 1.0
    return pad, col_b


def _unpack(P: Tensor) -> tuple[Tensor, ...]:
    """[A | b | C | η | J] -> A, b, C, η, J with b, η as (..., n, 1) columns."""
    n = P.shape[-2]
    return torch.split_with_sizes(P, (n, 1, n, 1, n), dim=-1)  # one dispatch for five views


def _per_step(M: Tensor, Bn: int, steps: int) -> Tensor:
    """A shared (n, n), per-member (B, n, n) or per-step (B, steps, n, n) matrix as
    (B, steps, n, n)."""
    if M.ndim == 4:
        return M
    M = M if M.ndim == 3 else M.expand(Bn, *M.shape)
    return M.unsqueeze(1).expand(Bn, steps, *M.shape[-2:])


def value_functions(A, Bu, d, Q, R, Qf, q, r, qN) -> tuple[Tensor, Tensor]:
    """S (B, N+1, n, n), s (B, N+1, n) of the LQ problem above, by one reverse scan."""
    Bn, N, n, m = Bu.shape
    RinvBr = _solve_positive_definite(R if R.ndim in (2, 4) else R.unsqueeze(1),
                                      torch.cat([Bu.mT, r.unsqueeze(-1)], dim=-1))[0]
    # δu = v − R⁻¹ r: ½ vᵀRv, dynamics δx⁺ = A δx + B v + (d − B R⁻¹ r)
    C = Bu @ RinvBr[..., :n]
    b = d - matvec(Bu, RinvBr[..., n])
    zeros = A.new_zeros(Bn, 1, n, 2 * n + 1)
    # J of every element symmetric bit for bit (the scan's combine keeps it so): a weight
    # formed by a BLAS product, L Lᵀ, may differ from its transpose in the last bit
    steps = torch.cat([A, b.unsqueeze(-1), symmetric_part(C), -q.unsqueeze(-1),
                       _per_step(symmetric_part(Q), Bn, N)], dim=-1)
    last = torch.cat([zeros, -qN[:, None, :, None], _per_step(symmetric_part(Qf), Bn, 1)],
                     dim=-1)
    (P,) = associative_scan(_combine, (torch.cat([steps, last], dim=1),), dim=1, reverse=True)
    _, _, _, eta, S = _unpack(P)
    return S, -eta.squeeze(-1)


LQ_METHODS = ("auto", "scan", "compiled")


def _quad(V: Tensor, M: Tensor) -> Tensor:
    """Σ over all but the member dim of vᵀ M v. V (B, ..., n), M (n, n) or (B, n, n)."""
    W = V.reshape(V.shape[0], -1, V.shape[-1])
    return (W * (W @ M)).sum((1, 2))


def step_model(S, s, dX, dU, Q, R, Qf, q, r, qN) -> Tensor:
    """(B, 3): the slope Σ_k q_kᵀδx_k + r_kᵀδu_k + q_Nᵀδx_N, the curvature Σ_k δx_kᵀQδx_k +
    δu_kᵀRδu_k + δx_NᵀQ_fδx_N (both of the half cost, along the step) and max_{k>=1}
    |s_k + S_k δx_k| (the costates' size), which the time-parallel merit function needs.
    R (m, m), (B, m, m) or per step (B, N, m, m)."""
    N = dU.shape[1]
    slope = (q * dX[:, :N]).sum((1, 2)) + (r * dU).sum((1, 2)) + (qN * dX[:, N]).sum(-1)
    control = (dU * matvec(R, dU)).sum((1, 2)) if R.ndim == 4 else _quad(dU, R)
    curvature = _quad(dX[:, :N], Q) + control + _quad(dX[:, N], Qf)
    costate = (s[:, 1:] + matvec(S[:, 1:], dX[:, 1:])).abs().flatten(1).amax(-1)
    return torch.stack([slope, curvature, costate], dim=-1)


def solve_lq(A, Bu, d, Q, R, Qf, q, r, qN, method: str = "auto", R_model=None
             ) -> ParallelLQSolution:
    """The LQ problem above: value functions, gains, the optimal (δX, δU) and their
    ``step_model`` with control weight ``R_model`` ((m, m) or (B, m, m); default R).

    ``method``: "scan" (the associative scans: O(log N) depth), "compiled" (the O(N) Riccati
    recursion as one compiled loop, ``compiled_lq``: CPU, numba, no grad) or "auto" (compiled
    where ``compiled_lq.applies``: CPU tensors without grad, numba installed)."""
    if method not in LQ_METHODS:
        raise ValueError(f"method must be one of {LQ_METHODS}, got {method!r}")
    Bn, N, n, m = Bu.shape
    if compiled_lq.chosen(method, A, Bu, d, Q, R, Qf, q, r, qN):
        out = compiled_lq.lq_solve(A, Bu, d, Q, R, Qf, q, r, qN, R_model)
        return ParallelLQSolution(*(t.to(A.device) for t in out))
    S, s = value_functions(A, Bu, d, Q, R, Qf, q, r, qN)
    S1, s1 = S[:, 1:], s[:, 1:]
    SB = S1 @ Bu
    Quu = Bu.mT @ SB + _per_step(R, Bn, N)
    Qu = r + matvec(Bu.mT, s1 + matvec(S1, d))
    rhs = torch.cat([Qu.unsqueeze(-1), SB.mT @ A], dim=-1)
    G, pd = _solve_positive_definite(0.5 * (Quu + Quu.mT), rhs)
    G = -G
    K = G[..., 1:]
    dX = affine_scan(A + Bu @ K, matvec(Bu, G[..., 0]) + d, A.new_zeros(Bn, n), method="scan")
    dU = G[..., 0] + matvec(K, dX[:, :N])
    finite = torch.isfinite(G).flatten(1).all(-1) & torch.isfinite(dX).flatten(1).all(-1)
    model = step_model(S, s, dX, dU, Q, R if R_model is None else R_model, Qf, q, r, qN)
    return ParallelLQSolution(S, s, G, dX, dU, pd.all(-1) & finite, model)
