"""The adjoint LQ problem of ``implicit`` and its sweeps, batched over members.

    min Σ_k ½ [w_x; w_u]ᵀ H_k [w_x; w_u] − ḡ_kᵀ [w_x; w_u] + ½ w_xNᵀ H_N w_xN − ḡ_XNᵀ w_xN
    s.t. w_x{k+1} = A_k w_xk + B_k w_uk,  w_x0 = 0   (and w_u = 0 on fixed controls).

Every tensor that does not depend on the sweep's running value (the augmented Jacobians and
stage matrices, their time-major copies) is built for all steps in one batched call; the
sequential sweeps then do a handful of ops per step.  The sweeps are dispatch-bound for small
n: a batched matmul of 1024 3 × 4 matrices costs ~60 µs on CPU, an elementwise op on the same
data ~3 µs, so with one control and a small state the Riccati step runs in a batch-last layout
(every matrix entry a contiguous (B,) row) as broadcast products and the closed-form scalar
solve.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torch_ilqr._internal.linalg import matvec, symmetric_part
from torch_ilqr.lq.riccati import augment

# m = 1 and 1 + n <= this: the batch-last closed-form Riccati step
SCALAR_CONTROL_MAX_STATE = 8
# batched products with at most this many multiplications per matrix are broadcast
SMALL_PRODUCT_MAX = 64


def affine_sweep(M: Tensor, c: Tensor, y: Tensor, reverse: bool = False) -> Tensor:
    """All states of y_{k+1} = M_k y_k + c_k from y_0 = y (or, ``reverse``, of
    y_k = M_k y_{k+1} + c_k from y_N = y).  M (B, N, n, n), c (B, N, n), y (B, n) ->
    (B, N+1, n) with y_0..y_N.  One ``baddbmm`` per step into a preallocated time-major output.
    """
    Bn, N, n = c.shape
    Mt = M.transpose(0, 1).contiguous()
    ct = c.transpose(0, 1).unsqueeze(-1).contiguous()
    out = c.new_empty(N + 1, Bn, n, 1)
    steps = reversed(range(N)) if reverse else range(N)
    src, dst = (1, 0) if reverse else (0, 1)
    out[N if reverse else 0] = y.unsqueeze(-1)
    for k in steps:
        torch.baddbmm(ct[k], Mt[k], out[k + src], out=out[k + dst])
    return out.squeeze(-1).transpose(0, 1)


def eliminate(H: Tensor, Bu: Tensor, gU: Tensor, fixed: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The adjoint problem with the controls ``fixed`` (B, N, m) bool held at w_u = 0: their
    columns of B_k, rows and columns of H_k and entries of ḡ_U are zeroed and their H_uu
    diagonal set to 1, so each is a decoupled ½ w² term whose minimizer is 0."""
    free = ~fixed
    n = Bu.shape[-2]
    keep = torch.cat([torch.ones_like(free[..., :1]).expand(*free.shape[:-1], n), free], -1)
    H = torch.where(keep.unsqueeze(-1) & keep.unsqueeze(-2), H, torch.zeros((), dtype=H.dtype))
    H[..., n:, n:] += torch.diag_embed(fixed.to(H.dtype))
    return H, Bu * free.unsqueeze(-2), gU * free


def adjoint_lq(H: Tensor, HN: Tensor, A: Tensor, Bu: Tensor, gX: Tensor, gU: Tensor,
               fixed: Tensor | None = None):
    """Solve the adjoint LQ problem (module docstring).

    H (B, N, n+m, n+m), HN (B, n, n) or (n, n), A (B, N, n, n), Bu (B, N, n, m),
    gX (B, N+1, n), gU (B, N, m); ``fixed`` (B, N, m) bool, controls held at zero (active
    bounds) or None.  Returns w_x (B, N+1, n) (w_x0 = 0), w_u (B, N, m), ν (B, N, n)
    (ν[:, k] = ν_{k+1}) and ok (B,) (every Q_uu positive definite: the second-order
    sufficient condition held).
    """
    if fixed is not None:
        H, Bu, gU = eliminate(H, Bu, gU, fixed)
    Bn, N, m = gU.shape
    n = gX.shape[-1]
    g = torch.cat([gX[:, :N], gU], dim=-1)
    if m == 1 and 1 + n <= SCALAR_CONTROL_MAX_STATE:
        return _adjoint_scalar_control(H, HN, A, Bu, g, gX[:, N])[:4]
    G, ok, _ = _riccati_general(H, HN, A, Bu, g, gX[:, N])
    # closed loop w_x{k+1} = (A_k + B_k K_k) w_xk + B_k k_k
    P = small_matmul(Bu, G)
    wx = affine_sweep(P[..., 1:] + A, P[..., 0], gX.new_zeros(Bn, n))
    wu = G[..., 0] + matvec(G[..., 1:], wx[:, :N])
    # multipliers ν_k = H_k,x [w_x; w_u] − ḡ_Xk + A_kᵀ ν_{k+1}: the first two terms at once
    c = matvec(H[:, :, :n], torch.cat([wx[:, :N], wu], dim=-1)) - gX[:, :N]
    nuN = matvec(HN, wx[:, N]) - gX[:, N]
    nu = affine_sweep(A.mT, c, nuN, reverse=True)[:, 1:]
    return wx, wu, nu, ok


def small_matmul(X: Tensor, Y: Tensor) -> Tensor:
    """X @ Y for batched small matrices: a broadcast product and sum where the inner dimension
    is 1 or the matrices are tiny (a batched matmul pays ~60 ns per matrix on CPU)."""
    if X.shape[-1] == 1:
        return X * Y
    if X.shape[-2] * X.shape[-1] * Y.shape[-1] <= SMALL_PRODUCT_MAX:
        return (X.unsqueeze(-1) * Y.unsqueeze(-3)).sum(-2)
    return X @ Y


def _terminal(HN: Tensor, gN: Tensor) -> Tensor:
    """[[0, −ḡ_Nᵀ], [−ḡ_N, H_N]] (B, 1+n, 1+n), symmetric bit for bit."""
    Bn, n = gN.shape
    S = gN.new_zeros(Bn, 1 + n, 1 + n)
    S[:, 0, 1:] = -gN
    S[:, 1:, 0] = -gN
    S[:, 1:, 1:] = symmetric_part(HN)
    return S


def _riccati_general(H: Tensor, HN: Tensor, A: Tensor, Bu: Tensor, g: Tensor,
                     gN: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Gains [k | K] (B, N, m, 1+n), ok (B,) and S_0 (B, 1+n, 1+n) of the augmented Riccati
    sweep
    (``lqr.augmented_riccati_step`` without shift or box): with F̃ = augment(A_k, B_k) and
    L = [[0, −ḡ_kᵀ], [−ḡ_k, H_k]], H̃ = F̃ᵀ S F̃ + L, G = −Q_uu⁻¹ H̃_ux̃ and
    S ← H̃_x̃x̃ − H̃_ux̃ᵀ Q_uu⁻¹ H̃_ux̃, from S = [[0, −ḡ_Nᵀ], [−ḡ_N, H_N]].  g (B, N, n+m).
    F̃ and L are built per step: for larger n and m the all-steps copies cost more memory
    traffic than the per-step ops."""
    Bn, N, m = Bu.shape[0], Bu.shape[1], Bu.shape[-1]
    n1 = A.shape[-1] + 1
    S = _terminal(HN, gN)
    G = A.new_empty(N, Bn, m, n1)
    ok = torch.ones(Bn, dtype=torch.bool, device=A.device)
    for k in reversed(range(N)):
        F = augment(A[:, k], Bu[:, k])
        L = torch.nn.functional.pad(H[:, k], (1, 0, 1, 0))
        L[:, 0, 1:] = -g[:, k]
        L[:, 1:, 0] = -g[:, k]
        Hk = torch.baddbmm(L, F.mT, S @ F)
        rhs = Hk[:, n1:, :n1]
        Quu = Hk[:, n1:, n1:]  # FᵀSF: symmetric up to rounding only
        chol, info = torch.linalg.cholesky_ex(symmetric_part(Quu) if m > 1 else Quu)
        torch.cholesky_solve(rhs, chol, out=G[k])
        ok &= info == 0
        S = torch.baddbmm(Hk[:, :n1, :n1], rhs.mT, G[k], alpha=-1.0)
        S = symmetric_part(S)
    return -G.transpose(0, 1), ok, S


def _adjoint_scalar_control(H: Tensor, HN: Tensor, A: Tensor, Bu: Tensor, g: Tensor,
                            gN: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """``adjoint_lq``'s outputs and S_0 (B, 1+n, 1+n) for m = 1 in a batch-last layout:
    every entry of the augmented matrices F̃_k = augment(A_k, B_k),
    L_k = [[0, −ḡ_kᵀ], [−ḡ_k, H_k]] is a contiguous (B,) row, so
    the products of the sweeps are broadcast multiplies and sums, the Riccati solve is a
    division (gains −h / q with h = H̃_ux̃, q = Q_uu) and S ← H̃_x̃x̃ − h hᵀ / q one ``addcmul``.
    The forward sweep runs on [1; w_x] with the closed loop F̃_k [I; G_k] (all steps at once),
    and ν_k = L_k,x [1; w_x; w_u] + A_kᵀ ν_{k+1}."""
    Bn, N, n = A.shape[:3]
    n1 = n + 1
    F = A.new_zeros(N, n1, n1 + 1, Bn)
    F[:, 0, 0] = 1.0
    F[:, 1:, 1:n1] = A.permute(1, 2, 3, 0)
    F[:, 1:, n1] = Bu[..., 0].permute(1, 2, 0)
    L = A.new_empty(N, n1 + 1, n1 + 1, Bn)
    L[:, 0, 0] = 0.0
    L[:, 1:, 1:] = H.permute(1, 2, 3, 0)
    L[:, 0, 1:] = -g.permute(1, 2, 0)
    L[:, 1:, 0] = L[:, 0, 1:]
    rows, cols, Ls = F.unsqueeze(1).unbind(0), F.unsqueeze(3).unbind(0), L.unbind(0)
    S = _terminal(HN, gN).permute(1, 2, 0).unsqueeze(2)
    G = A.new_empty(N, n1, Bn)  # −[k | K]
    q = A.new_empty(N, Bn)
    for k in reversed(range(N)):
        SF = (S * rows[k]).sum(1)
        Hk = (cols[k] * SF.unsqueeze(1)).sum(0) + Ls[k]
        h = Hk[n1, :n1]
        q[k] = Hk[n1, n1]
        torch.div(h, q[k], out=G[k])
        S = torch.addcmul(Hk[:n1, :n1], h.unsqueeze(1), G[k].unsqueeze(0), value=-1.0)
        S = (S + S.transpose(0, 1)).mul_(0.5).unsqueeze(2)  # symmetric bit for bit
    closed = torch.addcmul(F[:, :, :n1], F[:, :, n1:], G.unsqueeze(1), value=-1.0).unbind(0)
    Z = A.new_empty(N + 1, n1, Bn)  # [1; w_x]
    Z[0, 0] = 1.0
    Z[0, 1:] = 0.0
    for k in range(N):
        torch.sum(closed[k] * Z[k], 1, out=Z[k + 1])
    wu = -(G * Z[:N]).sum(1, keepdim=True)  # (N, 1, B)
    c = (L[:, 1:n1] * torch.cat([Z[:N], wu], 1).unsqueeze(1)).sum(2).unbind(0)
    At = F[:, 1:, 1:n1].unsqueeze(2).unbind(0)  # A_k as (n, 1, n, B)... summed over rows
    nu = A.new_empty(N, n, Bn)
    wx = Z[:, 1:].permute(2, 0, 1)
    nu[N - 1] = (matvec(HN, wx[:, N]) - gN).T
    for k in range(N - 1, 0, -1):
        torch.add(c[k], (At[k].squeeze(1) * nu[k].unsqueeze(1)).sum(0), out=nu[k - 1])
    return (wx.contiguous(), wu.permute(2, 0, 1).contiguous(), nu.permute(2, 0, 1).contiguous(),
            (q > 0).all(0), S.squeeze(2).permute(2, 0, 1))
