"""The LQ subproblem: the Riccati step, its backward sweep about a trajectory (iLQR's backward
pass), and finite-horizon discrete LQR (Theorem 2.3.1).

Shapes: S (..., n, n), s (..., n) value Hessian and gradient; A (..., n, n), B (..., n, m);
K (..., m, n), k (..., m).  All quantities refer to the half cost J/2 (the scale the thesis's
S_k, v_k live on); gains do not depend on that scale.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor

from torch_ilqr._internal.linalg import mm, symmetric_part
from torch_ilqr._internal.sparse import to_dense
from torch_ilqr._internal.validation import as_tensor, check_psd
from torch_ilqr.costs.base import StageModels
from torch_ilqr.costs.quadratic import QuadraticCost
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.box_qp import box_qp, free_solve


@dataclass(frozen=True)
class RiccatiStep:
    S: Tensor   # (..., n, n) value Hessian at step k (thesis S_k)
    s: Tensor   # (..., n)    value gradient at step k (thesis v_k)
    K: Tensor   # (..., m, n) feedback gain: u = ū + k + K (x − x̄)
    k: Tensor   # (..., m)    feed-forward
    d1: Tensor  # (...)       kᵀ Q_u      (first-order model decrease)
    d2: Tensor  # (...)       kᵀ Q_uu k   (second-order term)
    ok: Tensor  # (...) bool  Q_uu (+ shift) was positive definite


def levenberg_marquardt_shift(Quu: Tensor, mu: Tensor) -> Tensor:
    """Q_uu + mu · (tr Q_uu / m) · I: a shift relative to Q_uu's own scale.  mu (...,)."""
    m = Quu.shape[-1]
    if m == 1:  # Q_uu (1 + mu), one fused op
        return torch.addcmul(Quu, Quu, mu[..., None, None])
    shift = mu * Quu.diagonal(dim1=-2, dim2=-1).sum(-1) / m
    return Quu + shift[..., None, None] * torch.eye(m, dtype=Quu.dtype, device=Quu.device)


def riccati_step(
    S: Tensor,
    s: Tensor,
    A: Tensor,
    B: Tensor,
    Q: Tensor,
    R: Tensor,
    qx: Tensor,
    ru: Tensor,
    mu: Tensor | None = None,
) -> RiccatiStep:
    """One backward step of the Q-function recursion (thesis eqs. 2.16-2.19).

    qx = Q (x_k − x*_r) and ru = R u_k are the running cost's gradients at the nominal point.
    ``mu`` (...,) is a relative Levenberg–Marquardt shift: Q_uu + mu · (tr Q_uu / m) · I.
    With mu = 0: K = −(BᵀSB + R)⁻¹ BᵀSA (thesis −K), k = −K_v v − K_u u, S_k and v_k as
    eqs. (2.17)-(2.18). With mu > 0 the value update is the one consistent with the shifted
    gains (Tassa, Erez & Todorov 2012, eq. 11).  The step itself is
    ``augmented_riccati_step`` (the solver's), in the thesis's (S, s) notation.
    """
    n = S.shape[-1]
    lead = torch.broadcast_shapes(S.shape[:-2], s.shape[:-1], A.shape[:-2], B.shape[:-2],
                                  qx.shape[:-1], ru.shape[:-1])
    St = S.new_zeros(*lead, 1 + n, 1 + n)  # constant 0: the new one is the model change
    St[..., 0, 1:] = s
    St[..., 1:, 0] = s
    St[..., 1:, 1:] = S
    g = torch.cat([qx.expand(*lead, -1), ru.expand(*lead, -1)], dim=-1)
    L = stage_matrices(stage_cost_matrix(Q, R), g)
    step = augmented_riccati_step(St, augment(A, B).expand(*lead, 1 + n, -1), L, mu)
    k, K = step.G[..., 0], step.G[..., 1:]
    d1 = (k * step.Qu).sum(-1)
    # the constant entry is c_k = 2 kᵀQ_u + kᵀQ_uu k (c_{k+1} = 0), so d2 = c_k − 2 d1
    return RiccatiStep(step.S[..., 1:, 1:], step.S[..., 1:, 0], K, k, d1,
                       step.S[..., 0, 0] - 2.0 * d1, step.ok)


def augment(A: Tensor, B: Tensor) -> Tensor:
    """F̃ (..., 1+n, 1+n+m) = [[1, 0, 0], [0, A, B]], so that [1; x⁺] = F̃ [1; x; u]."""
    n, m = A.shape[-1], B.shape[-1]
    F = A.new_zeros(*A.shape[:-2], 1 + n, 1 + n + m)
    F[..., 0, 0] = 1.0
    F[..., 1:, 1 : 1 + n] = A
    F[..., 1:, 1 + n :] = B
    return F


def stage_cost_matrix(Q: Tensor, R: Tensor) -> Tensor:
    """blockdiag(0, Q, R) (..., 1+n+m, 1+n+m); Q, R shared or per member."""
    n, m = Q.shape[-1], R.shape[-1]
    lead = torch.broadcast_shapes(Q.shape[:-2], R.shape[:-2])
    L = Q.new_zeros(*lead, 1 + n + m, 1 + n + m)
    L[..., 1 : 1 + n, 1 : 1 + n] = Q
    L[..., 1 + n :, 1 + n :] = R
    return L


def stage_matrices(L: Tensor, g: Tensor) -> Tensor:
    """L (…, 1+n+m, 1+n+m) with the gradients g (…, n+m) in row and column 0: the stage
    cost's quadratic model in homogeneous coordinates.  g may carry extra leading dims."""
    out = L.expand(*g.shape[:-1], *L.shape[-2:]).clone()
    out[..., 0, 1:] = g
    out[..., 1:, 0] = g
    return out


def _solve_positive_definite(M: Tensor, rhs: Tensor) -> tuple[Tensor, Tensor]:
    """M⁻¹ rhs and whether M is positive definite.  M (..., m, m), rhs (..., m, k).

    m = 1 is a division (a batched Cholesky factor-and-solve costs ~100× more for scalars).
    """
    if M.shape[-1] == 1:
        return rhs / M, M[..., 0, 0] > 0.0  # (a float literal: no scalar-tensor cast)
    chol, info = torch.linalg.cholesky_ex(M)
    return torch.cholesky_solve(rhs, chol), info == 0


@dataclass(frozen=True)
class AugmentedStep:
    S: Tensor    # (..., 1+n, 1+n) [[c, sᵀ], [s, S]] at step k
    G: Tensor    # (..., m, 1+n)   [k | K]: u = ū + k + K (x − x̄)
    Hu: Tensor   # (..., m, 1+n)   [Q_u | Q_ux]
    ok: Tensor   # (...) bool, Q_uu (+ shift) positive definite

    @property
    def Qu(self) -> Tensor:
        """(..., m) Q_u, so that kᵀ Q_u is the first-order model decrease."""
        return self.Hu[..., 0]


def _blocks(H: Tensor, n1: int) -> tuple[Tensor, Tensor, Tensor]:
    """Views H_x̃x̃ (..., n1, n1), H_ux̃ (..., m, n1), Q_uu (..., m, m) of H (..., n1+m, n1+m)."""
    sizes = [n1, H.shape[-1] - n1]
    top, bottom = torch.split_with_sizes(H, sizes, dim=-2)
    Hu, Quu = torch.split_with_sizes(bottom, sizes, dim=-1)
    return top.narrow(-1, 0, n1), Hu, Quu


def _policy_value(Hxx: Tensor, G: Tensor, Quu: Tensor, Hu: Tensor, exact: bool) -> Tensor:
    """S_k of the policy δu = G [1; δx]: the symmetric part of H_x̃x̃ + Gᵀ V with V = H_ux̃
    when G is the exact minimizer −Q_uu⁻¹ H_ux̃ (then Gᵀ Q_uu G = −Gᵀ H_ux̃), else
    V = Q_uu G + 2 H_ux̃ (any G: Gᵀ Q_uu G + Gᵀ H_ux̃ + H_ux̃ᵀ G, symmetrized).
    Hxx (..., n1, n1), G, Hu (..., m, n1), Quu (..., m, m)."""
    if G.shape[-2] == 1:  # scalar control: the products are outer products, i.e. broadcasts
        V = Hu if exact else torch.addcmul(2.0 * Hu, Quu, G)
        return symmetric_part(torch.addcmul(Hxx, G.mT, V))
    V = Hu if exact else mm(Quu, G).add_(Hu, alpha=2.0)
    return symmetric_part(Hxx + mm(G.mT, V))


def augmented_riccati_step(S: Tensor, F: Tensor, L: Tensor, mu: Tensor | None = None,
                           box: tuple[Tensor, Tensor] | None = None) -> AugmentedStep:
    """The step of ``riccati_step`` in homogeneous coordinates [1; δx; δu].

    S (..., 1+n, 1+n) the augmented value matrix at k+1, F = augment(A_k, B_k), L =
    stage_matrices(stage_cost_matrix(Q, R), [Q (x_k − x*_r); R u_k]).  Then H = FᵀSF + L holds
    Q_x, Q_u, Q_xx, Q_ux, Q_uu at once, the gains are one solve and S_k one product:
    S_k = H_x̃x̃ + H_ux̃ᵀ [k | K].  The top-left entry c accumulates the model's predicted
    change: c_k − c_{k+1} = 2 kᵀQ_u + kᵀQ_uu k (μ = 0: kᵀQ_u).
    ``box`` = (lower, upper) (..., m) bounds on δu: k solves the box QP (``box_qp``) and K's
    rows of the clamped controls are zero (Tassa, Mansard & Todorov 2014).
    """
    n1 = S.shape[-1]
    H = mm(F.mT, mm(S, F)) + L
    Hxx, Hu, Quu = _blocks(H, n1)
    if Quu.shape[-1] > 1:  # FᵀSF is symmetric only up to rounding; Q_uu is factored as such
        Quu = symmetric_part(Quu)
    Quu_reg = Quu if mu is None else levenberg_marquardt_shift(Quu, mu)
    if box is not None:
        return _boxed_step(Hxx, Hu, Quu, Quu_reg, box)
    G, ok = _solve_positive_definite(Quu_reg, Hu)
    G = -G
    # μ = 0: exact minimizer; μ > 0: the value of the shifted gains (Tassa, Erez & Todorov
    # 2012, eq. 11)
    return AugmentedStep(_policy_value(Hxx, G, Quu, Hu, exact=mu is None), G, Hu, ok)


def _boxed_step(Hxx: Tensor, Hu: Tensor, Quu: Tensor, Quu_reg: Tensor, box) -> AugmentedStep:
    """The bounded step: k from the box QP, K on the free controls, S of that policy."""
    qp = box_qp(Quu_reg, Hu[..., 0], box[0], box[1])
    if Quu.shape[-1] == 1:  # scalar control: no factorization
        K = torch.where(qp.free.unsqueeze(-1), Hu[..., 1:] / Quu_reg, 0.0)
    else:
        K, ok = free_solve(Quu_reg, qp.free, Hu[..., 1:])
        qp = dataclasses.replace(qp, ok=qp.ok & ok)
    G = torch.cat([qp.x.unsqueeze(-1), -K], dim=-1)
    return AugmentedStep(_policy_value(Hxx, G, Quu, Hu, exact=False), G, Hu, qp.ok)


# -- the iLQR backward pass: the Riccati step swept over a trajectory ----------------------
# Precompute the augmented Jacobians of all steps when they take at most this many entries;
# beyond it (large n) they are built step by step, which costs nothing next to the products.
AUGMENT_ALL_MAX_ENTRIES = 2**25


@dataclass(frozen=True)
class BackwardPass:
    G: Tensor   # (B, N, m, 1+n) [k | K] per step
    d1: Tensor  # (B,) Σ kᵀ Q_u
    d2: Tensor  # (B,) Σ kᵀ Q_uu k
    ok: Tensor  # (B,) bool, every Q_uu was positive definite and everything stayed finite
    finite: Tensor  # (B,) bool, gains and value function stayed finite

    @property
    def K(self) -> Tensor:
        """(B, N, m, n) feedback gains."""
        return self.G[..., 1:]

    @property
    def k(self) -> Tensor:
        """(B, N, m) feed-forward terms."""
        return self.G[..., 0]

    def expected_change(self, alpha: Tensor | float) -> Tensor:
        """Model-predicted change of J (full scale) for step size alpha: 2αd1 + α²d2."""
        return 2.0 * alpha * self.d1 + alpha * alpha * self.d2


class Jacobians:
    """A_k, B_k of every step, handed out per step in the augmented form augment(A_k, B_k).

    A (B, N, n, n) dense, or None with ``sparse`` = (pattern, values): a ``ColumnPattern`` of
    A's nonzeros and their values (B, N, nnz), as ``DiscreteDynamics.sparse_linearize`` gives
    them; ``.A`` is then formed on first use.
    """

    def __init__(self, A: Tensor | None, Bu: Tensor, sparse=None):
        if A is None and sparse is None:
            raise ValueError("Jacobians needs a dense A or its sparse form")
        self._A, self.Bu, self.sparse = A, Bu, sparse
        n, m = Bu.shape[-2], Bu.shape[-1]
        self.small = Bu.shape[0] * Bu.shape[1] * (n + 1) * (n + m + 1) <= AUGMENT_ALL_MAX_ENTRIES
        self._steps = None

    @property
    def A(self) -> Tensor:
        """(B, N, n, n) dense."""
        if self._A is None:
            self._A = self.sparse[0].dense(self.sparse[1])
        return self._A

    def select(self, idx: Tensor) -> Jacobians:
        """The Jacobians of members ``idx``."""
        sparse = None if self.sparse is None else (self.sparse[0], self.sparse[1][idx])
        return Jacobians(None if self._A is None else self._A[idx], self.Bu[idx], sparse)

    def __getitem__(self, t: int) -> Tensor:
        if self.small and self._steps is None:
            # time-major (N, B, ·, ·): each step's matrices contiguous (at large B a slice of a
            # member-major tensor strides across pages, and the batched products slow down ~3x)
            self._steps = augment(self.A.transpose(0, 1), self.Bu.transpose(0, 1)).unbind(0)
        if self._steps is not None:
            return self._steps[t]
        return augment(self.A[:, t], self.Bu[:, t])

    def closed_loop(self, G: Tensor, t: int | None = None) -> tuple[Tensor, Tensor]:
        """(B_t k_t, A_t + B_t K_t) under the gains G = [k | K] (B, N, m, 1+n): of every step,
        (B, N, n) and (B, N, n, n), or of step t only, (B, n) and (B, n, n)."""
        A, Bu, Gt = (self.A, self.Bu, G) if t is None else (self.A[:, t], self.Bu[:, t], G[:, t])
        P = Bu @ Gt
        return P[..., 0], P[..., 1:] + A


BACKWARD_METHODS = ("auto", "torch", "compiled")


def backward_pass(
    A: Tensor, Bu: Tensor, X: Tensor, U: Tensor, cost: QuadraticCost, mu: Tensor | None = None,
    method: str = "auto",
) -> BackwardPass:
    """Riccati sweep about (X, U). A (B,N,n,n), Bu (B,N,n,m), X (B,N+1,n), U (B,N,m).
    ``method`` as ``ILQR(backward=...)``."""
    return _backward(Jacobians(A, Bu), X, U, cost, mu, method=method)


def _backward(F: Jacobians, X: Tensor, U: Tensor, cost, mu: Tensor | None, box=None,
              method: str = "auto"):
    """The sweep; ``box`` a ``ControlBounds`` (B, N, m) or None (unbounded, the fast path).

    A cost with a ``quadratize(X, U)`` method (``AutodiffCost``) gives per-step stage models
    (B, N, 1+n+m, 1+n+m) and the terminal (B, 1+n, 1+n); a ``QuadraticCost`` its closed form.
    ``method``: "torch" (the step as batched torch products, any device, autograd), "compiled"
    (one compiled recursion per member, ``compiled_lq.riccati_backward``: an unbounded
    QuadraticCost on CPU tensors without grad, numba installed; A in CSC form when sparse)
    or "auto" (compiled where it can run, else torch).
    """
    if method not in BACKWARD_METHODS:
        raise ValueError(f"backward must be one of {BACKWARD_METHODS}, got {method!r}")
    if mu is not None and not bool(mu.any()):
        mu = None  # the unshifted step is the same step, with half the work
    if method != "torch":
        compiled = _compiled_backward(F, X, U, cost, mu, box, method == "compiled")
        if compiled is not None:
            return compiled
    N = U.shape[1]
    if isinstance(cost, StageModels):
        Ls, S = cost.quadratize(X, U)
        Ls = Ls.unbind(1)
    else:
        Ls, S = _quadratic_models(cost, X, U, F.small)
    lo, hi = box.deltas(U) if box is not None else (None, None)
    steps = [None] * N
    for t in reversed(range(N)):
        steps[t] = augmented_riccati_step(S, F[t], Ls[t], mu,
                                          None if box is None else (lo[t], hi[t]))
        S = steps[t].S
    G = torch.stack([st.G for st in steps], dim=1)
    Qu = torch.stack([st.Hu for st in steps], dim=1)[..., 0]
    ok = torch.stack([st.ok for st in steps], dim=-1).all(-1)
    d1 = (G[..., 0] * Qu).sum((-1, -2))
    d2 = S[:, 0, 0] - 2.0 * d1  # c_0 = Σ (2 kᵀQ_u + kᵀQ_uu k)
    finite = finite_rows(G) & torch.isfinite(d1 + d2)
    return BackwardPass(G, d1, d2, ok & finite, finite)


def _compiled_backward(F: Jacobians, X, U, cost, mu, box, required: bool):
    """The compiled sweep's BackwardPass, or None where it does not apply (``required``: a
    ValueError saying why instead)."""
    unsupported = ("control bounds" if box is not None else
                   "an AutodiffCost" if isinstance(cost, StageModels) else None)
    if unsupported is not None:
        if required:
            raise ValueError(f'backward="compiled" solves the unbounded LQ step of a '
                             f"QuadraticCost; it does not support {unsupported}")
        return None
    Q, Qf = to_dense(cost.Q), to_dense(cost.Qf)
    A = F.sparse[1] if F.sparse is not None else F.A
    method = "compiled" if required else "auto"
    inputs = (A, F.Bu, X, U, Q, cost.R, Qf) + (() if mu is None else (mu,))
    if not compiled_lq.chosen(method, *inputs):  # (before the gradients: a GPU solve's path)
        return None
    qx, ru, sN = cost.gradients(X, U)
    if not compiled_lq.chosen(method, qx, ru, sN):  # a target that requires grad
        return None
    pattern = None
    if F.sparse is not None:
        pattern, A = F.sparse
    elif (pattern := compiled_lq.column_pattern(A)) is not None:
        A = pattern.gather(A)  # A's nonzeros only: O(n · nnz) products per step
    G, d1, d2, pd, finite = compiled_lq.riccati_backward(A, F.Bu, Q, cost.R, Qf, qx, ru, sN,
                                                         mu, pattern=pattern)
    return BackwardPass(G, d1, d2, pd & finite, finite)


def _quadratic_models(cost: QuadraticCost, X: Tensor, U: Tensor, small: bool):
    """A QuadraticCost's stage models per step (shared matrices, gradients in row 0) and its
    terminal value matrix [[0, s_Nᵀ], [s_N, Q_f]] (B, 1+n, 1+n)."""
    Bn, N, _ = U.shape
    n = X.shape[-1]
    qx, ru, sN = cost.gradients(X, U)
    g = torch.cat([qx, ru], dim=-1)
    L = stage_cost_matrix(to_dense(cost.Q), cost.R)  # a sparse weight: dense here (n small)
    if small:  # time-major (N, B, ·, ·), as ``Jacobians``; a per-member L (B, ·, ·) broadcasts
        Ls = stage_matrices(L, g.transpose(0, 1)).unbind(0)
    else:
        Ls = [stage_matrices(L, g[:, t]) for t in range(N)]
    S = X.new_zeros(Bn, 1 + n, 1 + n)
    S[:, 0, 1:] = sN
    S[:, 1:, 0] = sN
    S[:, 1:, 1:] = symmetric_part(to_dense(cost.Qf))  # every S_k symmetric bit for bit
    return Ls, S


def finite_rows(*tensors: Tensor) -> Tensor:
    """(B,) bool: every entry of member b of every tensor (B, ...) is finite."""
    ok = torch.ones(tensors[0].shape[0], dtype=torch.bool, device=tensors[0].device)
    for t in tensors:
        ok &= torch.isfinite(t.reshape(t.shape[0], -1)).all(-1)
    return ok



@dataclass(frozen=True)
class LQRSolution:
    """Finite-horizon LQR: u_k = −K_k x_k.  K (..., N, m, n), P (..., N+1, n, n)."""

    K: Tensor
    P: Tensor
    A: Tensor
    B: Tensor

    def rollout(self, x0: Tensor) -> tuple[Tensor, Tensor]:
        """Closed loop from x0 (..., n): X (..., N+1, n), U (..., N, m)."""
        N = self.K.shape[-3]
        xs, us = [x0], []
        for k in range(N):
            u = -(self.K[..., k, :, :] @ xs[-1].unsqueeze(-1)).squeeze(-1)
            A, B = _at(self.A, k), _at(self.B, k)
            xs.append((A @ xs[-1].unsqueeze(-1) + B @ u.unsqueeze(-1)).squeeze(-1))
            us.append(u)
        return torch.stack(xs, -2), torch.stack(us, -2)

    def cost(self, x0: Tensor) -> Tensor:
        """Optimal cost x0ᵀ P_0 x0 of eq. (2.2) with zero target. x0 (..., n) -> (...)."""
        return (x0 * (self.P[..., 0, :, :] @ x0.unsqueeze(-1)).squeeze(-1)).sum(-1)


def _at(M: Tensor, k: int) -> Tensor:
    return M if M.ndim == 2 else M[..., k, :, :]


def lqr(A, B, Q, R, Qf, N: int) -> LQRSolution:
    """Finite-horizon discrete LQR for x_{k+1} = A_k x_k + B_k u_k and cost (2.2), target 0.

    A (n, n) or (..., N, n, n); B (n, m) or (..., N, n, m); Q, Qf (n, n) PSD; R (m, m) PD.
    Recursion: P_N = Q_f, K_k = (BᵀP_{k+1}B + R)⁻¹ BᵀP_{k+1}A, P_k = Q + AᵀP_{k+1}(A − B K_k).
    Theorem 2.3.1 as printed adds Q to P_{k+1} inside the gain and leaves it out of P_k: that
    is the same recursion for a cost whose state term runs over k = 1..N instead of 0..N−1
    (it coincides with this one when Q = 0). This function solves eq. (2.2) exactly.
    """
    A = as_tensor(A, "A")
    B = as_tensor(B, "B", dtype=A.dtype)
    Q = as_tensor(Q, "Q", dtype=A.dtype)
    R = as_tensor(R, "R", dtype=A.dtype)
    Qf = as_tensor(Qf, "Qf", dtype=A.dtype)
    N = int(N)
    if N < 1:
        raise ValueError(f"N must be >= 1, got {N}")
    n, m = A.shape[-1], B.shape[-1]
    if A.shape[-2] != n or B.shape[-2] != n:
        raise ValueError(f"A must be (..., n, n) and B (..., n, m), got {tuple(A.shape)}, "
                         f"{tuple(B.shape)}")
    for M, name in ((A, "A"), (B, "B")):
        if M.ndim > 2 and M.shape[-3] != N:
            raise ValueError(f"{name} per step must have N = {N} steps, got {tuple(M.shape)}")
    check_psd(Q, "Q", strict=False)
    check_psd(Qf, "Qf", strict=False)
    check_psd(R, "R", strict=True)
    if Q.shape != (n, n) or Qf.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"Q, Qf must be ({n}, {n}) and R ({m}, {m}), got {tuple(Q.shape)}, "
                         f"{tuple(Qf.shape)}, {tuple(R.shape)}")
    lead = torch.broadcast_shapes(A.shape[:-3] if A.ndim > 2 else (), B.shape[:-3] if B.ndim > 2
                                  else ())
    S = Q.new_zeros(*lead, 1 + n, 1 + n)
    S[..., 1:, 1:] = symmetric_part(Qf)  # every P_k symmetric bit for bit
    L = stage_cost_matrix(Q, R)
    Ks, Ps = [], [S[..., 1:, 1:]]
    for k in reversed(range(N)):
        step = augmented_riccati_step(S, augment(_at(A, k), _at(B, k)), L)
        S = step.S
        Ks.append(-step.G[..., 1:])
        Ps.append(S[..., 1:, 1:])
    return LQRSolution(torch.stack(Ks[::-1], -3), torch.stack(Ps[::-1], -3), A, B)
