"""General twice-differentiable costs, differentiated by ``torch.func`` for the solver.

J(X, U) = φ(x_N) + Σ_{k<N} ℓ(x_k, u_k)

``running_cost(x, u, *running_params)``: x (..., n), u (..., m) -> (...); ``terminal_cost(x,
*terminal_params)``: x (..., n) -> (...).  Optional per-member, per-step data go in
``running_params`` (tensors (B, N, ...)) and ``terminal_params`` ((B, ...)), e.g. tracking
references or the multipliers of ``augmented_lagrangian``.  With ``hessian="gauss_newton"`` the
functions return residuals r (..., p) and the cost is |r|², with the Hessian 2 JᵀJ.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.func import jacfwd, jacrev, vmap

from torch_ilqr.costs.base import StageModels

HESSIANS = ("exact", "gauss_newton")


def _derivatives(fn, z: Tensor, params: tuple, split: int | None, gauss_newton: bool):
    """Half-scale gradient and Hessian of fn at every row of z (P, d): (P, d), (P, d, d).

    ``split``: fn takes (z[:split], z[split:], *params) (a running cost) or (z, *params)."""

    def f(zi, *pi):
        return fn(zi[:split], zi[split:], *pi) if split is not None else fn(zi, *pi)

    if gauss_newton:
        def residual(zi, *pi):
            r = f(zi, *pi)
            return r, r
        J, r = vmap(jacrev(residual, has_aux=True))(z, *params)  # (P, p, d), (P, p)
        return (J.mT @ r.unsqueeze(-1)).squeeze(-1), J.mT @ J

    def grad(zi, *pi):
        g = torch.func.grad(f)(zi, *pi)
        return g, g
    H, g = vmap(jacfwd(grad, has_aux=True))(z, *params)
    return 0.5 * g, 0.5 * H


class AutodiffCost(StageModels, nn.Module):
    """J(X, U) = terminal_cost(x_N) + Σ_k running_cost(x_k, u_k), exact derivatives by vmap.

    ``state_dim`` and ``control_dim`` (optional) are checked against the dynamics.  The solver's
    backward pass takes ``quadratize``'s stage models (exact Hessians); where a stage Hessian
    is indefinite (a non-convex ℓ or φ) its negative eigenvalues are set to 0, and with
    ``line_search=True`` the Levenberg–Marquardt shift keeps Q_uu positive definite.
    """

    def __init__(self, running_cost, terminal_cost, *, state_dim: int | None = None,
                 control_dim: int | None = None, hessian: str = "exact",
                 running_params: tuple = (), terminal_params: tuple = ()):
        super().__init__()
        if not callable(running_cost) or not callable(terminal_cost):
            raise ValueError("running_cost and terminal_cost must be callables "
                             "(x, u) -> (...) and x -> (...)")
        if hessian not in HESSIANS:
            raise ValueError(f"hessian must be one of {HESSIANS}, got {hessian!r}")
        self.running_cost, self.terminal_cost = running_cost, terminal_cost
        self.state_dim, self.control_dim = state_dim, control_dim
        self.hessian = hessian
        self.running_params = tuple(torch.as_tensor(p) for p in running_params)
        self.terminal_params = tuple(torch.as_tensor(p) for p in terminal_params)
        sizes = {p.shape[0] for p in self.running_params + self.terminal_params}
        if len(sizes) > 1:
            raise ValueError(f"running_params and terminal_params must share the member dim, "
                             f"got sizes {sorted(sizes)}")
        self.batch_size = sizes.pop() if sizes else None

    @classmethod
    def from_quadratic(cls, cost) -> AutodiffCost:
        """The ``QuadraticCost`` with shared terms as an AutodiffCost (a test reference)."""
        if cost.batch_size is not None or cost.sparse:
            raise ValueError("from_quadratic needs a dense QuadraticCost with shared terms")
        Q, R, Qf, xr, xf = cost.Q, cost.R, cost.Qf, cost.running_target, cost.target

        def running(x, u):
            dx = x - xr
            return (dx * (dx @ Q)).sum(-1) + (u * (u @ R)).sum(-1)

        def terminal(x):
            dx = x - xf
            return (dx * (dx @ Qf)).sum(-1)
        return cls(running, terminal, state_dim=cost.state_dim, control_dim=cost.control_dim)

    def _with(self, running_params, terminal_params, batch_size) -> AutodiffCost:
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new.running_params, new.terminal_params = running_params, terminal_params
        new.batch_size = batch_size
        return new

    def like(self, x: Tensor) -> AutodiffCost:
        """This cost with its parameters on x's dtype and device."""
        cast = lambda ps: tuple(p.to(device=x.device, dtype=x.dtype)  # noqa: E731
                                if p.is_floating_point() else p.to(x.device) for p in ps)
        return self._with(cast(self.running_params), cast(self.terminal_params),
                          self.batch_size)

    def select(self, idx: Tensor) -> AutodiffCost:
        """The cost of members ``idx`` (self without per-member parameters)."""
        if self.batch_size is None:
            return self
        pick = lambda ps: tuple(p.index_select(0, idx) for p in ps)  # noqa: E731
        return self._with(pick(self.running_params), pick(self.terminal_params),
                          int(idx.numel()))

    def _value(self, out: Tensor) -> Tensor:
        return (out * out).sum(-1) if self.hessian == "gauss_newton" else out

    def running(self, X: Tensor, U: Tensor) -> Tensor:
        """Per-step cost. X (B, N, n), U (B, N, m) -> (B, N)."""
        return self._value(self.running_cost(X, U, *self.running_params))

    def terminal(self, x: Tensor) -> Tensor:
        """x (B, n) -> (B,)."""
        return self._value(self.terminal_cost(x, *self.terminal_params))

    def evaluate(self, X: Tensor, U: Tensor) -> Tensor:
        """J per member. X (B, N+1, n), U (B, N, m) -> (B,)."""
        N = U.shape[-2]
        return self.terminal(X[..., N, :]) + self.running(X[..., :N, :], U).sum(-1)

    def forward(self, X: Tensor, U: Tensor) -> Tensor:
        return self.evaluate(X, U)

    def _params(self, params: tuple, lead: tuple) -> tuple:
        """Parameters broadcast to the (B, N) or (B,) points and flattened with them."""
        points = 1
        for d in lead:
            points *= d
        return tuple(p.expand(*lead, *p.shape[len(lead):]).reshape(points, *p.shape[len(lead):])
                     for p in params)

    def quadratize(self, X: Tensor, U: Tensor) -> tuple[Tensor, Tensor]:
        """Half-cost quadratic models: stage L (B, N, 1+n+m, 1+n+m) = [[0, gᵀ], [g, H]] of
        ℓ/2 at (x_k, u_k), and the terminal [[0, g_Nᵀ], [g_N, H_N]] (B, 1+n, 1+n) of φ/2."""
        Bn, N, m = U.shape
        n = X.shape[-1]
        gn = self.hessian == "gauss_newton"
        z = torch.cat([X[:, :N], U], dim=-1).reshape(Bn * N, n + m)
        g, H = _derivatives(self.running_cost, z, self._params(self.running_params, (Bn, N)),
                            n, gn)
        L = _homogeneous(g.reshape(Bn, N, n + m), H.reshape(Bn, N, n + m, n + m))
        gN, HN = _derivatives(self.terminal_cost, X[:, N],
                              self._params(self.terminal_params, (Bn,)), None, gn)
        return L, _homogeneous(gN, HN)


def _homogeneous(g: Tensor, H: Tensor) -> Tensor:
    """[[0, gᵀ], [g, H]] (..., 1+d, 1+d) from g (..., d), H (..., d, d), symmetrized."""
    d = g.shape[-1]
    M = g.new_zeros(*g.shape[:-1], 1 + d, 1 + d)
    M[..., 0, 1:] = g
    M[..., 1:, 0] = g
    M[..., 1:, 1:] = _psd(0.5 * (H + H.mT))
    return M


def _psd(H: Tensor) -> Tensor:
    """H with negative eigenvalues set to 0 where it is indefinite (a convex model of a
    non-convex cost, so the backward pass stays well posed); a PSD H is returned as is."""
    if H.shape[-1] == 0:
        return H
    w, V = torch.linalg.eigh(H)
    bad = w[..., 0] < -1e-12 * w.abs().amax(-1).clamp(min=1e-300)
    if not bool(bad.any()):
        return H
    clipped = (V * w.clamp(min=0.0).unsqueeze(-2)) @ V.mT
    return torch.where(bad[..., None, None], clipped, H)
