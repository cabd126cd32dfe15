"""Gradients through an iLQR solution by implicit differentiation of its KKT conditions.

At a converged solution (X, U) with costates λ the Lagrangian
    ℒ = J(X, U; θ) + Σ_k λ_{k+1}ᵀ (f(x_k, u_k; θ) − x_{k+1}),   x_0 = x0,
is stationary in (X_{1..N}, U, λ).  For output cotangents (ḡ_X, ḡ_U, ḡ_J) one LQ problem with
the *exact* Lagrangian Hessian H_k = ∇²_{(x,u)}(l_k + λ_{k+1}ᵀ f) (cost Hessian plus
costate-weighted second derivatives of the dynamics, by double-backward autograd over all
(member, step) pairs) gives the adjoint w = (w_x, w_u, ν):
    min Σ_k ½ [w_x; w_u]ᵀ H_k [w_x; w_u] − ḡ_kᵀ [w_x; w_u] + ½ w_xNᵀ 2Q_f w_xN − ḡ_XNᵀ w_xN
    s.t. w_x{k+1} = A_k w_xk + B_k w_uk,  w_x0 = 0,
solved by one Riccati sweep batched over members (``_adjoint``).  Then
θ̄ = −∂_θ (wᵀ ∇_z ℒ) + ḡ_J ∂_θ ℒ (one double-backward autograd call over all steps); x0 has a
closed form.  With control bounds the controls at a bound are fixed (w_u = 0, dropped from the
adjoint LQ); with an ``AutodiffCost`` the cost's exact Hessian comes from autograd.  The
Gauss–Newton model iLQR iterates with (no second derivatives of f) would give wrong gradients
for nonlinear dynamics.  See docs/differentiable.md.
"""

from __future__ import annotations

import dataclasses
import warnings

import torch
from torch import Tensor

from torch_ilqr._internal.sparse import SparseMatrix, to_dense
from torch_ilqr.costs.autodiff import AutodiffCost
from torch_ilqr.costs.quadratic import QuadraticCost
from torch_ilqr.dynamics import DiscretizedSystem
from torch_ilqr.lq.adjoint import adjoint_lq, affine_sweep, matvec
from torch_ilqr.lq.riccati import Jacobians, _backward
from torch_ilqr.solvers.bounds import ControlBounds
from torch_ilqr.solvers.result import ILQRResult, Status

NONCONVERGED = ("nan", "zero")


# -- which inputs carry gradients ------------------------------------------------------------
def grad_inputs(solver) -> list[Tensor]:
    """Tensors of the solver's cost and dynamics (parameters and buffers, an AutodiffCost's
    ``running_params`` and ``terminal_params``) that require grad."""
    seen, out = set(), []
    for mod in (solver.cost, solver.dynamics):
        for t in list(mod.parameters()) + list(mod.buffers()) + list(_cost_params(solver.cost)):
            if t.requires_grad and id(t) not in seen:
                seen.add(id(t))
                out.append(t)
    return out


def _cost_params(cost) -> tuple[Tensor, ...]:
    """An AutodiffCost's ``running_params`` and ``terminal_params`` (no others)."""
    if isinstance(cost, AutodiffCost):
        return cost.running_params + cost.terminal_params
    return ()


def cost_like(cost, x: Tensor):
    """``cost.like(x)`` with the casts recorded by autograd (also inside a backward pass),
    so that gradients reach the cost's own tensors in their own dtype and device; a
    RuntimeError where a tensor requiring grad lost its graph in the cast (its gradient would
    silently be zero)."""
    with torch.enable_grad():
        cast = cost.like(x)
    if cast is cost:
        return cost
    pairs = (zip(cost._buffers.values(), cast._buffers.values(), strict=True)
             if isinstance(cost, QuadraticCost) else
             zip(_cost_params(cost), _cost_params(cast), strict=True))
    for before, after in pairs:
        if before.requires_grad and not _reaches(after, before):
            raise RuntimeError(f"implicit gradients: casting the cost from {before.dtype} on "
                               f"{before.device} to {x.dtype} on {x.device} cut a tensor "
                               f"requiring grad from its graph")
    return cast


def _reaches(after: Tensor, before: Tensor) -> bool:
    """Whether gradients of ``after`` flow back to ``before`` (a leaf or a graph node)."""
    if after is before:
        return True
    if not after.requires_grad:
        return False
    with torch.enable_grad():
        g, = torch.autograd.grad(after, before, torch.ones_like(after), retain_graph=True,
                                 allow_unused=True)
    return g is not None


def needs_grad(solver, x0) -> bool:
    """True when grad mode is on and x0 or any model tensor requires grad."""
    if not torch.is_grad_enabled():
        return False
    return bool(isinstance(x0, Tensor) and x0.requires_grad) or bool(grad_inputs(solver))


# -- the dynamics as a twice-differentiable function at the solution -------------------------
def step_surrogate(dynamics, X: Tensor, U: Tensor, A: Tensor):
    """φ(x, u) (B, N, n) equal to the step at (X, U) with exact first and second derivatives.

    Explicit maps are their own ``step``.  Backward Euler (a Newton solve, not differentiable
    twice by autograd) is replaced by two chord steps y ← y − A* r(y) from y* = X_{k+1}, with
    r(y) = y − x − dt f(y, u) and A* = dx⁺/dx = (I − dt f_y)⁻¹ at the solution: each step
    multiplies the error by O(ε), so the result is y(x, u) + O(ε³).
    """
    if not _discretized(dynamics, "backward_euler"):
        return dynamics.step
    if dynamics._descriptor() is not None:
        raise NotImplementedError("gradients through a sparse descriptor system's backward "
                                  "Euler step are not supported; use sparse=False (dense)")
    Y, f, dt = X[:, 1:].detach(), dynamics.system, dynamics.dt
    Ad = A.detach()

    def phi(x: Tensor, u: Tensor) -> Tensor:
        y = Y
        for _ in range(2):
            r = y - x - dt * f(y, u)
            y = y - (Ad @ r.unsqueeze(-1)).squeeze(-1)
        return y
    return phi


def lagrangian_hessian(phi, cost, X: Tensor, U: Tensor, lam: Tensor, *,
                       quadratic: bool = False) -> Tensor:
    """H_k (B, N, n+m, n+m) = ∇²_{(x,u)} (l_k + λ_{k+1}ᵀ φ) at every (member, step) pair.

    The dynamics term is differentiated for all pairs at once (``_curvature``: pairs are
    independent), so per-member models that read their member from the leading dim work as
    they are.  With
    ``quadratic`` (φ a polynomial of degree <= 2 in (x, u), e.g. explicit Euler of a
    QuadraticSystem) ∇²φ_i is constant: it is computed once per member, at step 0, for the n
    outputs (λ = e_i), and contracted with λ_{k+1} — N/n times less work.
    """
    B, N, m = U.shape
    n = X.shape[-1]
    Xk, Uk, lam = X[:, :N].detach(), U.detach(), lam.detach()
    if quadratic:
        eye_n = torch.eye(n, dtype=X.dtype, device=X.device).expand(B, n, n).contiguous()
        Hi = _curvature(phi, Xk[:, :1].expand(B, n, n).contiguous(),
                        Uk[:, :1].expand(B, n, m).contiguous(), eye_n)
        H = torch.einsum("bki,bijl->bkjl", lam, Hi)
    else:
        H = _curvature(phi, Xk, Uk, lam)
    if isinstance(cost, QuadraticCost):
        Q, R = _dense(cost.Q), _dense(cost.R)
        H[..., :n, :n] += 2.0 * (Q.unsqueeze(1) if Q.ndim == 3 else Q)
        H[..., n:, n:] += 2.0 * (R.unsqueeze(1) if R.ndim == 3 else R)
    else:  # the exact Hessian of ℓ (the solver's model may be PSD-clipped or Gauss–Newton)
        H += _curvature(lambda x, u: cost.running(x, u).unsqueeze(-1), Xk, Uk,
                        X.new_ones(B, N, 1))
    return H


def terminal_hessian(cost, X: Tensor) -> Tensor:
    """∇²l_N: 2 Q_f ((n, n) or (B, n, n)) for a QuadraticCost, else (B, n, n) by autograd."""
    if isinstance(cost, QuadraticCost):
        return 2.0 * _dense(cost.Qf)
    xN = X[:, -1:].detach()
    return _curvature(lambda x, u: cost.terminal(x[:, 0])[:, None, None], xN,
                      xN.new_zeros(*xN.shape[:2], 0), xN.new_ones(xN.shape[0], 1, 1))[:, 0]


def cost_gradients(cost, X: Tensor, U: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """∇_x l_k (B, N, n), ∇_u l_k (B, N, m), ∇l_N (B, n) (full scale) at (X, U)."""
    if isinstance(cost, QuadraticCost):
        return tuple(2.0 * t.detach() for t in cost.gradients(X, U))
    with torch.enable_grad():
        x, u = X.detach().requires_grad_(True), U.detach().requires_grad_(True)
        gx, gu = torch.autograd.grad(cost.evaluate(x, u).sum(), (x, u))
    N = U.shape[1]
    return gx[:, :N], gu, gx[:, N]


def _curvature(phi, Xk: Tensor, Uk: Tensor, lam: Tensor) -> Tensor:
    """∇²_{(x,u)} (λᵀ φ) (B, K, n+m, n+m), symmetrized, for Xk (B, K, n), Uk (B, K, m).

    Pairs are independent, so row j of every pair's Hessian is the gradient of Σ_pairs
    ∂(λᵀφ)/∂z_j: one first-order gradient with its graph, then n + m backward passes through
    it (plain autograd; 2–3× faster here than vmapping jvp(grad) over the directions).
    """
    n, m = Xk.shape[-1], Uk.shape[-1]
    with torch.enable_grad():
        x, u = Xk.detach().requires_grad_(True), Uk.detach().requires_grad_(True)
        gx, gu = torch.autograd.grad((lam * phi(x, u)).sum(), (x, u), create_graph=True,
                                     allow_unused=True)
        g = torch.cat([gx, torch.zeros_like(u) if gu is None else gu], dim=-1)
        rows = []
        for j in range(n + m):
            hx, hu = torch.autograd.grad(g[..., j].sum(), (x, u), retain_graph=j < n + m - 1,
                                         allow_unused=True)
            rows.append(torch.cat([torch.zeros_like(x) if hx is None else hx,
                                   torch.zeros_like(u) if hu is None else hu], dim=-1))
    H = torch.stack(rows, dim=-2)
    return 0.5 * (H + H.mT)


def _quadratic_step(dynamics) -> bool:
    """True when the step is a polynomial of degree <= 2 in (x, u): explicit Euler of a
    system that declares ``quadratic_vector_field`` (its Lagrangian curvature is constant)."""
    return _discretized(dynamics, "euler") and dynamics.system.quadratic_vector_field


def _discretized(dynamics, method: str) -> bool:
    """Whether ``dynamics`` is a ``DiscretizedSystem`` stepped by ``method``."""
    return isinstance(dynamics, DiscretizedSystem) and dynamics.method == method


def _dense(M) -> Tensor:
    return to_dense(M) if isinstance(M, SparseMatrix) else M.detach()


def costates(cost, X: Tensor, U: Tensor, A: Tensor, Bu: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """λ_1..λ_N (B, N, n), λ_0 (B, n) and the control-stationarity residual (B, N, m)
    ∇_u l_k + B_kᵀ λ_{k+1} (zero at an exact optimum; minus the bound multiplier at an active
    bound).  λ_N = ∇l_N, λ_k = ∇_x l_k + A_kᵀ λ_{k+1}."""
    qx, ru, sN = cost_gradients(cost, X, U)
    lam = affine_sweep(A.mT, qx, sN, reverse=True)
    residual = ru + matvec(Bu.mT, lam[:, 1:])
    return lam[:, 1:], lam[:, 0], residual


# -- the autograd node ------------------------------------------------------------------------
class _Solution(torch.autograd.Function):
    """Outputs X, U, J of a converged solve; backward is the implicit VJP."""

    @staticmethod
    def forward(ctx, state, x0, *params):
        ctx.state = state
        r = state["result"]
        return r.X.clone(), r.U.clone(), r.cost.clone()

    @staticmethod
    def backward(ctx, gX, gU, gJ):
        state = ctx.state
        solver, r = state["solver"], state["result"]
        X, U = r.X, r.U
        gX = torch.zeros_like(X) if gX is None else gX
        gU = torch.zeros_like(U) if gU is None else gU
        gJ = torch.zeros_like(r.cost) if gJ is None else gJ
        gx0, gparams = implicit_vjp(solver, state["x0"], X, U, r.status, gX, gU, gJ,
                                    state["params"], solver_policy(solver))
        return (None, gx0, *gparams)


def solver_policy(solver) -> str:
    """What members that did not converge get: ``solver.grad_nonconverged`` ("nan" default)."""
    policy = getattr(solver, "grad_nonconverged", "nan")
    if policy not in NONCONVERGED:
        raise ValueError(f"grad_nonconverged must be one of {NONCONVERGED}, got {policy!r}")
    return policy


def implicit_vjp(solver, x0: Tensor, X: Tensor, U: Tensor, status: Tensor, gX: Tensor,
                 gU: Tensor, gJ: Tensor, params: list[Tensor], policy: str = "nan"):
    """(x0̄ (B, n), [θ̄ for θ in params]) for output cotangents gX, gU, gJ at a solution."""
    dyn, cost = solver.dynamics, cost_like(solver.cost, X)
    N = U.shape[1]
    with torch.no_grad():
        A, Bu = dyn.linearize(X, U)
        lam, lam0, _ = costates(cost, X, U, A, Bu)
        phi = step_surrogate(dyn, X, U, A)
        H = lagrangian_hessian(phi, cost, X, U, lam, quadratic=_quadratic_step(dyn))
        HN = terminal_hessian(cost, X)
        wx, wu, nu, ok = adjoint_lq(H, HN, A, Bu, gX.detach(), gU.detach(),
                                    fixed_controls(solver, U))
        bad = (status != int(Status.CONVERGED)) | ~ok
        if bool(bad.any()):
            warnings.warn(f"implicit gradients: {int(bad.sum())} member(s) did not converge "
                          f"(or their adjoint LQ was not positive definite); they get "
                          f"{'NaN' if policy == 'nan' else 'zero'} gradients", stacklevel=3)
            fill = float("nan") if policy == "nan" else 0.0
            wx, wu, nu, gJ, gX0, lam0 = (_mask(t, bad, fill) for t in
                                         (wx, wu, nu, gJ.detach(), gX[:, 0].detach(), lam0))
        else:
            gX0, gJ = gX[:, 0].detach(), gJ.detach()
        n = X.shape[-1]
        Hxu0 = H[:, 0, :n, n:]
        gx0 = gX0 - (Hxu0 @ wu[:, 0].unsqueeze(-1)).squeeze(-1) \
            - (A[:, 0].mT @ nu[:, 0].unsqueeze(-1)).squeeze(-1) + gJ[:, None] * lam0
    if not params:
        return gx0, []
    with torch.enable_grad():
        Xin = X.detach().requires_grad_(True)
        Uin = U.detach().requires_grad_(True)
        lagr = cost.evaluate(Xin, Uin)
        if _any_of(params, solver.dynamics):
            F = phi(Xin[:, :N], Uin)
            lagr = lagr + (lam * F).sum((-1, -2))
        else:  # the dynamics terms of T and ℒ do not depend on θ: leave them out
            F = None
        hx, hu = torch.autograd.grad(lagr.sum(), (Xin, Uin), create_graph=True)
        T = (hx * wx).sum((-1, -2)) + (hu * wu).sum((-1, -2))
        if F is not None:
            T = T + (nu * F).sum((-1, -2))
        total = (gJ * lagr - T).sum()
        grads = torch.autograd.grad(total, params, allow_unused=True)
    return gx0, [torch.zeros_like(p) if g is None else g
                 for p, g in zip(params, grads, strict=True)]


def fixed_controls(solver, U: Tensor) -> Tensor | None:
    """(B, N, m) bool: the controls at a bound of ``solver.bounds`` (None without bounds).

    At a KKT point of the box-constrained problem a control strictly at its bound (nonzero
    multiplier) stays there under small perturbations, so its derivative is zero and the
    adjoint LQ drops it.  A control at its bound with a zero multiplier (weakly active) is
    fixed too: its derivative is one-sided, and this is the side where it stays at the bound
    (docs/differentiable.md)."""
    box = ControlBounds.resolve(solver.bounds, U.detach())
    if box is None:
        return None
    return (U.detach() <= box.lower) | (U.detach() >= box.upper)


def _any_of(params: list[Tensor], module) -> bool:
    """True when one of ``params`` is a parameter or buffer of ``module``."""
    ids = {id(t) for t in list(module.parameters()) + list(module.buffers())}
    return any(id(p) in ids for p in params)


def _mask(t: Tensor, bad: Tensor, fill: float) -> Tensor:
    shape = (-1,) + (1,) * (t.ndim - 1)
    return torch.where(bad.reshape(shape), torch.full_like(t, fill), t)


def attach(solver, result: ILQRResult, x0: Tensor) -> ILQRResult:
    """``result`` (batched) with X, U, cost carrying implicit gradients w.r.t. x0 (batched
    (B, n) or shared (n,)) and the model tensors that require grad."""
    Bn = result.X.shape[0]
    params = grad_inputs(solver)
    x0b = x0.expand(Bn, -1) if x0.ndim == 1 else x0
    state = {"solver": solver, "result": result, "x0": x0b.detach(), "params": params}
    X, U, J = _Solution.apply(state, x0b, *params)
    return dataclasses.replace(result, X=X, U=U, cost=J)


# -- unrolled gradients, for comparison -------------------------------------------------------
def unrolled(solver, x0: Tensor, U: Tensor, iterations: int) -> tuple[Tensor, Tensor, Tensor]:
    """X, U, J after ``iterations`` full iLQR steps from U (B, N, m) with autograd recording
    every one (Gauss–Newton backward pass, Algorithm 1 without line search; with the solver's
    control bounds, the box-QP backward pass and clamped forward pass).

    Start from a detached converged U to differentiate through the last k iterations, or from
    the initial guess to unroll the whole solve.  x0 (B, n).
    """
    from torch_ilqr.solvers.ilqr import _forward

    dyn, cost = solver.dynamics, cost_like(solver.cost, x0)
    U = U.detach()
    box = ControlBounds.resolve(solver.bounds, U)
    X = dyn.rollout(x0, U)
    for _ in range(int(iterations)):
        jac = Jacobians(*dyn.linearize(X, U))
        bw = _backward(jac, X, U, cost, None, box)
        X, U = _forward(dyn, X, U, bw.G, 1.0, None, box)
    return X, U, cost.evaluate(X, U)
