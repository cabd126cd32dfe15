"""Control bounds in the time-parallel mode: an active-set LQ step (scans or, on a CPU, the
compiled recursion: ``parallel_lqr.solve_lq``'s ``method``).

The associative scan cannot run a box QP per step, so each iteration fixes an active set and
solves the LQ subproblem (``parallel_lqr.solve_lq``) on the remaining controls:
  1. ν_k = R u_k + B_kᵀ λ_{k+1} (half the gradient of J in u_k with the defects held), λ the
     adjoint of the linearized dynamics (λ_N = q_N, λ_k = q_k + A_kᵀ λ_{k+1}: one reverse
     affine scan); a control on a bound whose ν pushes outward is clamped;
  2. clamped controls are eliminated (δu_i = 0: their B columns and r entries zeroed, their R
     rows and columns replaced by the diagonal), the rest solved by ``solve_lq``;
  3. a free control on a bound whose step leaves the box is clamped too and the members
     concerned are solved again (up to ``max_passes`` times), as in ``box_qp``.
The line search then clamps U + α δU onto the box and moves the states by the linear
response to the clipping (``project_candidates``).  At a fixed point (δU = 0, zero defects)
ν is the gradient of the bounded problem's Lagrangian: zero on the free controls, pushing
outward on the clamped ones, i.e. a KKT point.
Shapes: A (B, N, n, n), Bu (B, N, n, m), U, lower, upper, ν (B, N, m); R (B, m, m).
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from torch_ilqr._internal.linalg import matvec
from torch_ilqr.lq.parallel import ParallelLQSolution, solve_lq
from torch_ilqr.lq.scan import affine_scan

MAX_PASSES = 4


def control_gradient(A: Tensor, Bu: Tensor, qx: Tensor, ru: Tensor, qN: Tensor,
                     method: str = "auto") -> Tensor:
    """ν (B, N, m) = r_k + B_kᵀ λ_{k+1} with λ_N = q_N, λ_k = q_k + A_kᵀ λ_{k+1};
    ``method`` of ``solve_lq`` ("scan" scans, "compiled"/"auto" as there)."""
    N = Bu.shape[1]
    Z = affine_scan(A.mT.flip(1), qx.flip(1), qN, method=method)  # Z_j = λ_{N−j}
    return ru + matvec(Bu.mT, Z[:, :N].flip(1))


def restrict(Bu: Tensor, R: Tensor, ru: Tensor, free: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The LQ data with the clamped controls (``~free`` (B, N, m)) eliminated: B columns and
    r entries zeroed, R (B, m, m) -> (B, N, m, m) with those rows/columns set to its diagonal."""
    both = free.unsqueeze(-1) & free.unsqueeze(-2)
    eye = torch.eye(R.shape[-1], dtype=R.dtype, device=R.device)
    Rs = R.unsqueeze(1)
    return (Bu * free.unsqueeze(-2).to(Bu.dtype), torch.where(both, Rs, Rs * eye),
            torch.where(free, ru, torch.zeros((), dtype=ru.dtype, device=ru.device)))


def _pick(idx: Tensor, M: Tensor, per_member_ndim: int) -> Tensor:
    """Rows idx of a per-member tensor; a shared one (fewer dims) as is."""
    return M.index_select(0, idx) if M.ndim == per_member_ndim else M


def solve_bounded_lq(A, Bu, d, Q, R, Qf, qx, ru, qN, U, lower, upper,
                     max_passes: int = MAX_PASSES, method: str = "auto", R_model=None
                     ) -> tuple[ParallelLQSolution, Tensor]:
    """The active-set LQ step above: (solution with δU = 0 on the clamped controls, clamped
    (B, N, m) bool).  Q, Qf (n, n) or (B, n, n); R (B, m, m) the (regularized) control weight.
    No control on a bound: exactly ``solve_lq``.  ``method``, ``R_model`` as in
    ``solve_lq``."""
    at_lo, at_hi = U <= lower, U >= upper
    if not bool((at_lo | at_hi).any()):
        return (solve_lq(A, Bu, d, Q, R, Qf, qx, ru, qN, method, R_model),
                torch.zeros_like(at_lo))
    nu = control_gradient(A, Bu, qx, ru, qN, method)
    clamped = (at_lo & (nu > 0)) | (at_hi & (nu < 0))
    lq = _solve(A, Bu, d, Q, R, Qf, qx, ru, qN, ~clamped, method, R_model)
    for _ in range(max_passes):
        leave = ~clamped & ((at_lo & (lq.dU < 0)) | (at_hi & (lq.dU > 0)))
        rows = leave.flatten(1).any(-1).nonzero().squeeze(1)
        if rows.numel() == 0:
            break
        clamped = clamped | leave
        sub = _solve(*(t.index_select(0, rows) for t in (A, Bu, d)), _pick(rows, Q, 3),
                     R.index_select(0, rows), _pick(rows, Qf, 3),
                     *(t.index_select(0, rows) for t in (qx, ru, qN)),
                     ~clamped.index_select(0, rows), method,
                     None if R_model is None else _pick(rows, R_model, 3))
        lq = _merge(lq, rows, sub)
    return lq, clamped


def _solve(A, Bu, d, Q, R, Qf, qx, ru, qN, free, method, R_model) -> ParallelLQSolution:
    Bf, Rf, rf = restrict(Bu, R, ru, free)
    return solve_lq(A, Bf, d, Q, Rf, Qf, qx, rf, qN, method, R_model)


def _merge(whole: ParallelLQSolution, rows: Tensor, part: ParallelLQSolution
           ) -> ParallelLQSolution:
    """``whole`` with members ``rows`` replaced by ``part``."""
    fields = {}
    for f in dataclasses.fields(whole):
        t = getattr(whole, f.name).clone()
        t[rows] = getattr(part, f.name)
        fields[f.name] = t
    return ParallelLQSolution(**fields)



def project_candidates(X: Tensor, U: Tensor, dX: Tensor, dU: Tensor, alphas: Tensor, A: Tensor,
                       Bu: Tensor, K: Tensor, lower: Tensor, upper: Tensor,
                       method: str = "auto") -> tuple[Tensor, Tensor]:
    """Line-search candidates on the box, as the linear model of the sequential forward pass
    u = clamp(ū + α k + K δx): with e = clamp(U + α δU) − (U + α δU) the clipped part and D
    the unclipped entries, the states move by α δX + c with c⁺ = (A + B D K) c + B e (one
    affine scan) and U_α = clamp(U + α δU + D K c).  Moving X by α δX alone would open the
    defects B e wherever a control is clipped.
    X, dX (B, N+1, n), U, dU, lower, upper (B, N, m), K (B, N, m, n), alphas (na,) ->
    (X_α (na, B, N+1, n), U_α (na, B, N, m)); ``method`` as in ``solve_lq``."""
    a = alphas[:, None, None, None]
    Ut = U.unsqueeze(0) + a * dU.unsqueeze(0)
    Uc = torch.minimum(torch.maximum(Ut, lower), upper)
    Xc = X.unsqueeze(0) + a * dX.unsqueeze(0)
    na, Bn, N, m = Uc.shape
    e = (Uc - Ut).flatten(0, 1)
    rows = e.flatten(1).ne(0).any(-1).nonzero().squeeze(1)
    if rows.numel() == 0:
        return Xc, Uc
    member = rows % Bn
    Bm, Km = Bu.index_select(0, member), K.index_select(0, member)
    DK = Km * e.index_select(0, rows).eq(0).unsqueeze(-1).to(K.dtype)
    c = affine_scan(A.index_select(0, member) + Bm @ DK, matvec(Bm, e.index_select(0, rows)),
                    X.new_zeros(rows.numel(), X.shape[-1]), method=method)
    Xc = Xc.flatten(0, 1).index_add(0, rows, c).view_as(Xc)
    Uf = Uc.flatten(0, 1).index_add(0, rows, matvec(DK, c[:, :N]))
    return Xc, torch.minimum(torch.maximum(Uf.view_as(Uc), lower), upper)
